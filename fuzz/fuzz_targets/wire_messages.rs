//! The wire decoders of what crosses process boundaries (transitions, weights):
//! any bytes decode or are refused, never a panic; what decodes encodes to
//! bytes that decode to the same transition. (Not always to the same bytes: a
//! header with unknown flag bits or a non-zero pad word decodes when its
//! checksum matches; fuzz/artifacts/ kept such an input. Only a crafted message
//! can be like that; refusing it is left to do.)
#![no_main]

// messages.rs as himaq-common compiles it (iceoryx2's derive and serde only).
#[path = "../../common/src/messages.rs"]
#[allow(dead_code)]
mod messages;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(transition) = messages::Transition::decode(data) {
        // Compared as canonical bytes, so NaN payloads compare bit for bit.
        let canonical = transition.encode();
        let again = messages::Transition::decode(&canonical).map(|t| t.encode());
        assert_eq!(again, Ok(canonical), "a decoded transition round-trips");
    }
    let _ = messages::Weights::peek_version(data);
    let _ = messages::Weights::decode(data);
});
