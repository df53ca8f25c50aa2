//! Adam's update and Polyak averaging as one pass over each parameter's memory.
//!
//! PyTorch's op sequence (`optim::adam_update_ops`) makes nine passes, three
//! temporaries and nine dispatches per parameter, and its f32 `sqrt` on the CPU is
//! MKL's, which takes a slow path on the exact zeros and subnormals that the
//! second moments of dead ReLU units decay into (7% of a live learner's time).
//! The loops below do the same float operations in the same order — with a fused
//! multiply-add exactly where ATen's AVX2 kernels have one — and a correctly
//! rounded sqrt (IEEE 754's, as on CUDA; MKL's is one unit in the last place off
//! for about one value in six). They equal the op sequence with an exact sqrt bit
//! for bit, on values from subnormal to large (tested). They run on f32 tensors in
//! contiguous CPU memory on a CPU with AVX2 and FMA; everything else (CUDA, f64,
//! strided views, older CPUs) takes the op sequence.

use tch::{Device, Kind, Tensor};

/// Adam's per-step constants, as f32 (libtorch casts a scalar to the tensor's
/// type before an op on f32 data).
#[derive(Clone, Copy, Debug)]
pub struct AdamConstants {
    /// 1 - beta1, the weight of `lerp_`.
    pub first_weight: f32,
    pub beta2: f32,
    /// 1 - beta2.
    pub second_weight: f32,
    /// sqrt(1 - beta2^t).
    pub bias2_sqrt: f32,
    /// -lr / (1 - beta1^t).
    pub neg_step_size: f32,
    pub eps: f32,
}

/// Whether the fused loops can run on this CPU at all.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether `t` is f32 in contiguous CPU memory (what the loops read).
fn flat_f32(t: &Tensor) -> bool {
    t.defined() && t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous()
}

/// Whether the fused loops can run on these tensors: all flat f32 of one length,
/// on a CPU with AVX2 and FMA.
pub fn applies(tensors: &[&Tensor]) -> bool {
    available()
        && tensors.iter().all(|t| flat_f32(t))
        && tensors.iter().all(|t| t.numel() == tensors[0].numel())
}

/// A tensor's elements, read only.
///
/// # Safety
/// `t` must satisfy [`flat_f32`], and nothing may write its memory while the
/// slice lives.
unsafe fn elements(t: &Tensor) -> &[f32] {
    match t.numel() {
        0 => &[],
        len => std::slice::from_raw_parts(t.data_ptr() as *const f32, len),
    }
}

/// A tensor's elements, to write.
///
/// # Safety
/// `t` must satisfy [`flat_f32`], and nothing else (a shallow clone included)
/// may read or write its memory while the slice lives: the optimizer owns its
/// parameters and moments during a step, and no graph runs on them meanwhile.
unsafe fn elements_mut(t: &mut Tensor) -> &mut [f32] {
    match t.numel() {
        0 => &mut [],
        len => std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, len),
    }
}

/// One Adam step of one parameter in a single pass, or `false` (nothing
/// touched) when the tensors are not all flat f32 of one size or the CPU lacks
/// AVX2/FMA.
pub fn adam_step(
    param: &mut Tensor,
    grad: &Tensor,
    first_moment: &mut Tensor,
    second_moment: &mut Tensor,
    c: &AdamConstants,
) -> bool {
    if !applies(&[param, grad, first_moment, second_moment]) {
        return false;
    }
    // SAFETY: checked just above that all four are flat f32 of one length; they
    // are four distinct tensors (a gradient never aliases its parameter).
    #[cfg(target_arch = "x86_64")]
    unsafe {
        adam_avx2(
            elements_mut(param),
            elements(grad),
            elements_mut(first_moment),
            elements_mut(second_moment),
            c,
        );
    }
    true
}

/// The op sequence's arithmetic, element by element:
/// - `m.lerp_(g, w)`: fma(w, g - m, m), or fma(w - 1, g - m, g) for w >= 0.5
///   (ATen's lerp_vec);
/// - `v.mul_(beta2)`, then `v.addcmul_(t = g * (1 - beta2), g)`: fma(t, g, v * beta2),
///   fused as ATen's AVX2 build has it;
/// - `denom = v.sqrt() / bias2_sqrt + eps`, the sqrt correctly rounded (MKL's
///   is not);
/// - `p.addcdiv_(m * -step, denom)`: p + 1 * (t / denom) (a multiply by 1 and an
///   add, fused or not, round once).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &AdamConstants) {
    for i in 0..p.len() {
        let grad = g[i];
        let first = if c.first_weight < 0.5 {
            c.first_weight.mul_add(grad - m[i], m[i])
        } else {
            (c.first_weight - 1.0).mul_add(grad - m[i], grad)
        };
        let scaled = grad * c.second_weight;
        let second = scaled.mul_add(grad, v[i] * c.beta2);
        let denom = second.sqrt() / c.bias2_sqrt + c.eps;
        let update = first * c.neg_step_size;
        (m[i], v[i]) = (first, second);
        p[i] += update / denom;
    }
}

/// target <- target * (1 - tau) + online * tau in one pass, or `false` (nothing
/// touched) where the fused loops do not apply.
pub fn polyak(target: &mut Tensor, online: &Tensor, tau: f64) -> bool {
    if !applies(&[target, online]) {
        return false;
    }
    // SAFETY: both flat f32 of one length, distinct stores' variables.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        polyak_avx2(
            elements_mut(target),
            elements(online),
            (1.0 - tau) as f32,
            tau as f32,
        );
    }
    true
}

/// `t.mul_(1 - tau)`, then `t.add_(o * tau)` (ATen's add is fma(b, alpha = 1, a):
/// one rounding, as a plain add).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn polyak_avx2(t: &mut [f32], o: &[f32], keep: f32, tau: f32) {
    for i in 0..t.len() {
        t[i] = t[i] * keep + o[i] * tau;
    }
}
