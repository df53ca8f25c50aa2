//! The wire decoders of what crosses process boundaries (transitions, weights):
//! any bytes decode or are refused, never a panic; what decodes is canonical:
//! it encodes to the very bytes it came from (a header no encoder writes, such
//! as the one in corpus/wire_messages/ this target found, is refused:
//! `DecodeError::NonCanonical`).
#![no_main]

// messages.rs as himaq-common compiles it (iceoryx2's derive and serde only).
#[path = "../../common/src/messages.rs"]
#[allow(dead_code)]
mod messages;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(transition) = messages::Transition::decode(data) {
        // Compared as bytes, so NaN payloads compare bit for bit.
        assert_eq!(transition.encode(), data, "a decoded transition is canonical");
    }
    let _ = messages::Weights::peek_version(data);
    if let Ok(weights) = messages::Weights::decode(data) {
        let mut again = vec![0u8; messages::Weights::wire_len(weights.params.len())];
        messages::Weights::encode_into(weights.version, &weights.params, &mut again);
        assert_eq!(again, data, "decoded weights are canonical");
    }
});
