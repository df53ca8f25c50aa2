//! libtorch facts and device selection.

use tch::{nn, nn::Module, nn::OptimizerConfig, Device, Kind, Tensor};

use crate::config::DeviceChoice;

/// The libtorch version this build was linked against (checked by torch-sys at
/// build time against set-up's `build-version` file).
pub const LIBTORCH_VERSION: &str = "2.13.0";

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error("run.device = \"cuda\" but libtorch sees no CUDA device (this build has {0})")]
    NoCuda(&'static str),
}

/// Picks the tch device for a configured choice.
pub fn select_device(choice: DeviceChoice) -> Result<Device, DeviceError> {
    match choice {
        DeviceChoice::Cpu => Ok(Device::Cpu),
        DeviceChoice::Auto => Ok(Device::cuda_if_available()),
        DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        DeviceChoice::Cuda => Err(DeviceError::NoCuda("the CPU route of libtorch")),
    }
}

/// Applies `run.torch_threads` (0 keeps libtorch's default).
pub fn set_threads(threads: usize) {
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
}

/// Keeps freed tensor buffers in the process. glibc hands large freed blocks
/// back to the OS (mmap/munmap above its threshold, trimming the heap top) and
/// takes page faults to get them again, every update: a training step's
/// tensors are freed and reallocated at the same sizes. Measured on the RLPD
/// update (`himaq bench learner`): 114 -> 151 updates/s before glibc's own
/// threshold adapts, which takes many seconds. A no-op off glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only tunes the allocator; called before the threads that
    // allocate tensors start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// What a tiny training step reported: used by `himaq doctor`.
#[derive(Debug, Clone)]
pub struct SmokeReport {
    pub threads: i32,
    pub cuda_devices: i64,
    pub loss_before: f64,
    pub loss_after: f64,
}

/// One forward/backward/Adam step of a small MLP; checks the gradient moved the
/// loss and stayed finite.
pub fn smoke_test() -> Result<SmokeReport, String> {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = nn::seq()
        .add(nn::linear(vs.root() / "l1", 8, 16, Default::default()))
        .add_fn(|x| x.relu())
        .add(nn::linear(vs.root() / "l2", 16, 1, Default::default()));
    let mut opt = nn::Adam::default()
        .build(&vs, 1e-2)
        .map_err(|err| err.to_string())?;
    let x = Tensor::randn([64, 8], (Kind::Float, Device::Cpu));
    let y = x.sum_dim_intlist(1, true, Kind::Float);
    let loss = |x: &Tensor| (net.forward(x) - &y).square().mean(Kind::Float);
    let before = loss(&x);
    opt.backward_step(&before);
    let after = loss(&x);
    let (loss_before, loss_after) = (before.double_value(&[]), after.double_value(&[]));
    if !loss_before.is_finite() || !loss_after.is_finite() || loss_after >= loss_before {
        return Err(format!(
            "a gradient step did not lower the loss ({loss_before} -> {loss_after})"
        ));
    }
    Ok(SmokeReport {
        threads: tch::get_num_threads(),
        cuda_devices: tch::Cuda::device_count(),
        loss_before,
        loss_after,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_step_lowers_the_loss() {
        let report = smoke_test().unwrap();
        assert!(report.loss_after < report.loss_before);
    }

    #[test]
    fn cpu_is_always_selectable() {
        assert_eq!(select_device(DeviceChoice::Cpu).unwrap(), Device::Cpu);
    }
}
