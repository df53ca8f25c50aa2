fn main() {
    // The reference Python the integration tests hand scripts to (HIMAQ_REFERENCE_PYTHON
    // wins), as himaq-common's build finds it.
    let deps = himaq_build::NativeDeps::from_env();
    // remote_actors.rs links himaq-common (hence libtorch) to speak as a peer.
    deps.emit_rpaths();
    println!(
        "cargo:rustc-env=HIMAQ_DEFAULT_REFERENCE_PYTHON={}",
        deps.venv_dir.join("bin/python").display()
    );
}
