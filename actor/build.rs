fn main() {
    let deps = himaq_build::NativeDeps::from_env();
    deps.link_mujoco();
    deps.emit_rpaths();
    // The models folder set-up installed, used when neither config nor
    // HIMAQ_ASSETS names one.
    println!(
        "cargo:rustc-env=HIMAQ_DEFAULT_ASSETS={}",
        deps.assets_dir.display()
    );
}
