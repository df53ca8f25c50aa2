//! The restricted pickle reader on PyTorch policy files (its torch globals and
//! the legacy storage streams inside): a value or an error, never a panic.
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
    let _ = pickle::parse_torch_module(data);
});
