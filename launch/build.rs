fn main() {
    himaq_build::NativeDeps::from_env().emit_rpaths();
}
