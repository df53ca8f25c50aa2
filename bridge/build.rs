fn main() {
    // The unit tests link himaq-common, hence libtorch: find it at run time.
    himaq_build::NativeDeps::from_env().emit_rpaths();
}
