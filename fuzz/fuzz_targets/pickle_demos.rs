//! The restricted pickle reader on demonstration files: any input is a value or
//! an error, never a panic, a hang or an allocation past the input's size.
#![no_main]

// The reader's own source, as himaq-common compiles it (it needs only std and
// thiserror), so the target builds without the rest of the workspace.
#[path = "../../common/src/demos"]
mod demos {
    #[allow(dead_code)]
    pub mod pickle;
}
use demos::pickle;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = pickle::parse(data);
});
