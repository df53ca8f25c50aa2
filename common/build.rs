fn main() {
    let deps = himaq_build::NativeDeps::from_env();
    deps.emit_rpaths();
    // The reference Python for parity tests and benchmarks (HIMAQ_REFERENCE_PYTHON wins).
    println!(
        "cargo:rustc-env=HIMAQ_DEFAULT_REFERENCE_PYTHON={}",
        deps.venv_dir.join("bin/python").display()
    );
}
