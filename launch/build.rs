fn main() {
    himaq_build::NativeDeps::from_env().emit_rpaths();
    himaq_build::emit_git_revision();
}
