//! The wire decoders of what crosses process boundaries (transitions, weights):
//! any bytes decode or are refused, never a panic; what decodes encodes back
//! to the same bytes.
#![no_main]

// messages.rs as himaq-common compiles it (iceoryx2's derive and serde only).
#[path = "../../common/src/messages.rs"]
#[allow(dead_code)]
mod messages;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(transition) = messages::Transition::decode(data) {
        assert_eq!(transition.encode(), data, "a decoded transition re-encodes to its bytes");
    }
    let _ = messages::Weights::peek_version(data);
    let _ = messages::Weights::decode(data);
});
