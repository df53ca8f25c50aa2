//! Adam whose moments can be checkpointed. tch's optimizer keeps its state inside
//! libtorch where it cannot be saved, so a resumed run would restart Adam cold;
//! this one keeps the moments as tensors we own. The update is PyTorch's Adam
//! (no weight decay, no amsgrad), so defaults match the Python originals.

use std::collections::HashMap;

use tch::nn::VarStore;
use tch::{Kind, TchError, Tensor};

use crate::fused;

pub struct Adam {
    /// Trainable parameters, sorted by name (a stable order for saving).
    params: Vec<(String, Tensor)>,
    first_moment: Vec<Tensor>,
    second_moment: Vec<Tensor>,
    steps: i64,
    pub learning_rate: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    arithmetic: Arithmetic,
}

impl Adam {
    /// Adam over every trainable variable of `vs` (PyTorch's betas and eps).
    pub fn new(vs: &VarStore, learning_rate: f64) -> Self {
        Self::over(&[("", vs)], learning_rate)
    }

    /// One Adam over the trainable variables of several stores, each named
    /// `label.name` (`name` alone for an empty label), as one PyTorch optimizer
    /// over the parameters of several modules.
    pub fn over(stores: &[(&str, &VarStore)], learning_rate: f64) -> Self {
        let mut params: Vec<(String, Tensor)> = stores
            .iter()
            .flat_map(|(label, vs)| {
                vs.variables()
                    .into_iter()
                    .filter(|(_, t)| t.requires_grad())
                    .map(move |(name, t)| match *label {
                        "" => (name, t),
                        label => (format!("{label}.{name}"), t),
                    })
            })
            .collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |params: &[(String, Tensor)]| -> Vec<Tensor> {
            params.iter().map(|(_, p)| p.zeros_like()).collect()
        };
        Self {
            first_moment: zeros(&params),
            second_moment: zeros(&params),
            params,
            steps: 0,
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            arithmetic: Arithmetic::Fused,
        }
    }

    /// The fused pass where it applies (the default), or always PyTorch's op
    /// sequence on libtorch (`himaq bench learner` times both).
    pub fn set_fused(&mut self, fused: bool) {
        self.arithmetic = if fused {
            Arithmetic::Fused
        } else {
            Arithmetic::LibtorchOps
        };
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales gradients so that their global L2 norm is at most `max_norm`.
    pub fn clip_grad_norm(&mut self, max_norm: f64) {
        tch::no_grad(|| {
            let squares: Vec<Tensor> = self
                .params
                .iter()
                .filter(|(_, p)| p.grad().defined())
                .map(|(_, p)| p.grad().pow_tensor_scalar(2).sum(Kind::Float))
                .collect();
            if squares.is_empty() {
                return;
            }
            let norm = Tensor::stack(&squares, 0)
                .sum(Kind::Float)
                .sqrt()
                .double_value(&[]);
            if norm > max_norm {
                let scale = max_norm / (norm + 1e-6);
                for (_, p) in &self.params {
                    let mut grad = p.grad();
                    if grad.defined() {
                        let _ = grad.g_mul_scalar_(scale);
                    }
                }
            }
        });
    }

    /// One Adam step from the gradients already accumulated.
    pub fn step(&mut self) {
        self.step_on(false);
    }

    /// One Adam step, with the parameters split in two halves (by size) updated
    /// on two threads at once when `parallel` (the same values either way).
    pub fn step_on(&mut self, parallel: bool) {
        self.steps += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let scalars = StepScalars {
            beta1: b1,
            beta2: b2,
            bias2_sqrt: (1.0 - b2.powi(self.steps as i32)).sqrt(),
            step_size: self.learning_rate / (1.0 - b1.powi(self.steps as i32)),
            eps: self.eps,
            arithmetic: self.arithmetic,
        };
        let half = if parallel {
            half_by_size(&self.params)
        } else {
            self.params.len()
        };
        let (p0, p1) = self.params.split_at_mut(half);
        let (m0, m1) = self.first_moment.split_at_mut(half);
        let (v0, v1) = self.second_moment.split_at_mut(half);
        crate::parallel::join(
            parallel,
            || adam_update(p0, m0, v0, &scalars),
            || adam_update(p1, m1, v1, &scalars),
        );
    }

    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// Gradient step with the global gradient norm clipped first.
    pub fn backward_step_clip(&mut self, loss: &Tensor, max_norm: f64) {
        self.zero_grad();
        loss.backward();
        self.clip_grad_norm(max_norm);
        self.step();
    }

    /// The moments and step count, named under `prefix`, for a checkpoint.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = vec![(format!("{prefix}.steps"), Tensor::from(self.steps))];
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((
                format!("{prefix}.m.{name}"),
                self.first_moment[i].shallow_clone(),
            ));
            out.push((
                format!("{prefix}.v.{name}"),
                self.second_moment[i].shallow_clone(),
            ));
        }
        out
    }

    /// Restores what [`Adam::state_tensors`] saved.
    pub fn load_state(
        &mut self,
        saved: &HashMap<String, Tensor>,
        prefix: &str,
    ) -> Result<(), TchError> {
        let get = |key: String| -> Result<&Tensor, TchError> {
            saved
                .get(&key)
                .ok_or_else(|| TchError::FileFormat(format!("checkpoint lacks {key}")))
        };
        self.steps = crate::algos::counter(saved, &format!("{prefix}.steps"))?;
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (moments, tag) in [
                (&mut self.first_moment, "m"),
                (&mut self.second_moment, "v"),
            ] {
                let t = get(format!("{prefix}.{tag}.{name}"))?;
                if t.size() != p.size() {
                    return Err(TchError::Shape(format!(
                        "{prefix}.{tag}.{name}: saved {:?}, the network has {:?}",
                        t.size(),
                        p.size()
                    )));
                }
                tch::no_grad(|| moments[i].copy_(t));
            }
        }
        Ok(())
    }
}

/// The per-step constants of Adam's update.
struct StepScalars {
    beta1: f64,
    beta2: f64,
    bias2_sqrt: f64,
    step_size: f64,
    eps: f64,
    arithmetic: Arithmetic,
}

/// How an Adam step computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Arithmetic {
    /// One pass per parameter (`crate::fused`, its sqrt correctly rounded) where it
    /// applies, else [`Arithmetic::LibtorchOps`].
    Fused,
    /// PyTorch's op sequence on libtorch, whose f32 sqrt on the CPU is MKL's: one
    /// unit in the last place off the correctly rounded one for about one value
    /// in six; the rest is the fused pass's arithmetic.
    LibtorchOps,
    /// The op sequence with a correctly rounded sqrt: what the fused pass is
    /// tested against, bit for bit.
    #[cfg(test)]
    ExactSqrtOps,
}

impl StepScalars {
    fn as_f32(&self) -> fused::AdamConstants {
        fused::AdamConstants {
            first_weight: (1.0 - self.beta1) as f32,
            beta2: self.beta2 as f32,
            second_weight: (1.0 - self.beta2) as f32,
            bias2_sqrt: self.bias2_sqrt as f32,
            neg_step_size: -self.step_size as f32,
            eps: self.eps as f32,
        }
    }
}

/// One Adam step of each parameter that has a gradient: the fused pass where it
/// applies, else [`adam_update_ops`].
fn adam_update(
    params: &mut [(String, Tensor)],
    first_moment: &mut [Tensor],
    second_moment: &mut [Tensor],
    c: &StepScalars,
) {
    let constants = c.as_f32();
    tch::no_grad(|| {
        for (((_, p), m), v) in params.iter_mut().zip(first_moment).zip(second_moment) {
            let grad = p.grad();
            if !grad.defined() {
                continue;
            }
            let done =
                c.arithmetic == Arithmetic::Fused && fused::adam_step(p, &grad, m, v, &constants);
            if !done {
                adam_update_ops(p, &grad, m, v, c);
            }
        }
    });
}

/// PyTorch's single-tensor Adam op for op (lerp_, mul_ + addcmul_, sqrt / bias +
/// eps, addcdiv_), in place, with three temporaries per parameter instead of nine.
fn adam_update_ops(p: &mut Tensor, grad: &Tensor, m: &mut Tensor, v: &mut Tensor, c: &StepScalars) {
    let _ = m.lerp_(grad, 1.0 - c.beta1);
    let _ = v.g_mul_scalar_(c.beta2);
    let _ = v.addcmul_(&(grad * (1.0 - c.beta2)), grad);
    let mut denom = match c.arithmetic {
        #[cfg(test)]
        Arithmetic::ExactSqrtOps => correctly_rounded_sqrt(v),
        _ => v.sqrt(),
    };
    let _ = denom.g_div_scalar_(c.bias2_sqrt);
    let _ = denom.g_add_scalar_(c.eps);
    let _ = p.addcdiv_(&(&*m * -c.step_size), &denom);
}

/// sqrt rounded to nearest, as IEEE 754 (and CUDA) have it: through f64 it is
/// (53 bits are more than 2 x 24 + 2, so rounding twice rounds as once).
#[cfg(test)]
fn correctly_rounded_sqrt(v: &Tensor) -> Tensor {
    if v.kind() == Kind::Float && v.device() == tch::Device::Cpu {
        v.to_kind(Kind::Double).sqrt().to_kind(Kind::Float)
    } else {
        v.sqrt()
    }
}

/// Where to cut `params` so that both sides hold about as many numbers.
fn half_by_size(params: &[(String, Tensor)]) -> usize {
    let total: i64 = params.iter().map(|(_, p)| p.numel() as i64).sum();
    let mut before = 0i64;
    for (i, (_, p)) in params.iter().enumerate() {
        let after = before + p.numel() as i64;
        if 2 * after >= total {
            // Cut before or after this parameter, whichever is nearer the middle.
            return if total - 2 * before <= 2 * after - total {
                i
            } else {
                i + 1
            };
        }
        before = after;
    }
    params.len()
}

/// Polyak averaging: target <- (1 - tau) target + tau online, for variables with
/// the same names in both stores; in one pass per variable (`crate::fused`) when
/// `fused` and it applies, else with libtorch's ops (the same rounding).
pub fn soft_update(target: &mut VarStore, online: &VarStore, tau: f64, fused: bool) {
    let online = online.variables();
    tch::no_grad(|| {
        for (name, mut t) in target.variables() {
            let o = &online[&name];
            if !(fused && fused::polyak(&mut t, o, tau)) {
                // (1 - tau) t + tau o, in place (the same rounding).
                let _ = t.g_mul_scalar_(1.0 - tau);
                let _ = t.g_add_(&(o * tau));
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module};
    use tch::Device;

    /// The same steps as `torch.optim.Adam(lr=0.1)` on f(x) = sum((x - 3)^2) from
    /// x = [0, 1]: values computed with PyTorch 2.13.
    #[test]
    fn matches_pytorch_adam_on_a_quadratic() {
        let vs = VarStore::new(Device::Cpu);
        let x = vs.root().var_copy("x", &Tensor::from_slice(&[0.0f64, 1.0]));
        let mut adam = Adam::new(&vs, 0.1);
        for _ in 0..3 {
            let loss = (&x - 3.0).square().sum(Kind::Double);
            adam.backward_step(&loss);
        }
        let got = Vec::<f64>::try_from(&x).unwrap();
        // The store keeps f32, PyTorch's reference ran in f64.
        for (g, want) in got.iter().zip([0.29961847654925267f64, 1.299376607953535]) {
            assert!((g - want).abs() < 1e-6, "{got:?}");
        }
    }

    #[test]
    fn saved_moments_continue_bit_identically() {
        let _guard = crate::torch_rng_lock();
        let make = || {
            tch::manual_seed(0);
            let vs = VarStore::new(Device::Cpu);
            let net = nn::linear(vs.root() / "l", 3, 2, Default::default());
            (vs, net)
        };
        let input = Tensor::from_slice(&[0.5f32, -1.0, 2.0]).view([1, 3]);
        let step = |net: &nn::Linear, adam: &mut Adam| {
            adam.backward_step(&net.forward(&input).square().sum(Kind::Float));
        };
        let (vs_a, net_a) = make();
        let mut adam_a = Adam::new(&vs_a, 1e-2);
        for _ in 0..4 {
            step(&net_a, &mut adam_a);
        }
        // Stop after two steps, save, restore into fresh networks, go on.
        let (mut vs_b, net_b) = make();
        let mut adam_b = Adam::new(&vs_b, 1e-2);
        step(&net_b, &mut adam_b);
        step(&net_b, &mut adam_b);
        let saved: HashMap<String, Tensor> = adam_b
            .state_tensors("opt")
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let weights: Vec<(String, Tensor)> = vs_b
            .variables()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let (vs_c, net_c) = make();
        vs_b = vs_c;
        for (name, t) in &weights {
            tch::no_grad(|| vs_b.variables()[name].shallow_clone().copy_(t));
        }
        let mut adam_c = Adam::new(&vs_b, 1e-2);
        adam_c.load_state(&saved, "opt").unwrap();
        step(&net_c, &mut adam_c);
        step(&net_c, &mut adam_c);
        for (name, a) in vs_a.variables() {
            assert!(
                a.equal(&vs_b.variables()[&name]),
                "{name} differs after resume"
            );
        }
    }

    /// Values of either sign from 1e-26 to 1e13, with 5% zeros and 5% subnormals
    /// (where MKL's sqrt is slow).
    fn wide_range(n: i64, seed: i64) -> Tensor {
        tch::manual_seed(seed);
        let exponent = Tensor::rand([n], (Kind::Float, Device::Cpu)) * 90.0 - 60.0;
        let sign = (Tensor::rand([n], (Kind::Float, Device::Cpu)) - 0.5).sign();
        let values = exponent.exp() * sign;
        let pick = Tensor::rand([n], (Kind::Float, Device::Cpu));
        let values = values.where_self(&pick.ge(0.1), &Tensor::zeros_like(&values));
        values.where_self(
            &pick.lt(0.05).logical_not(),
            &(Tensor::ones_like(&values) * 1e-41),
        )
    }

    /// 40 steps of the fused pass and of the op sequence with an exact sqrt, from
    /// the same wide-range parameters and moments, agree in every bit.
    fn adam_steps_match_on_wide_values(beta1: f64) {
        let n = 100_003;
        let p = wide_range(n, 1);
        let m = wide_range(n, 2);
        let v = wide_range(n, 3).abs();
        // Leaves whose gradient is set to `grad` exactly: d/dp sum(p * grad) = grad.
        let leaf = || vec![("p".to_string(), p.copy().set_requires_grad(true))];
        let (mut fused_p, mut ops_p) = (leaf(), leaf());
        let (mut fused_m, mut ops_m) = (vec![m.copy()], vec![m.copy()]);
        let (mut fused_v, mut ops_v) = (vec![v.copy()], vec![v.copy()]);
        for step in 1..=40 {
            let grad = wide_range(n, 100 + step);
            for params in [&mut fused_p, &mut ops_p] {
                params[0].1.zero_grad();
                (&params[0].1 * &grad).sum(Kind::Float).backward();
            }
            let (p, g) = (&fused_p[0].1, fused_p[0].1.grad());
            assert!(fused::applies(&[p, &g, &fused_m[0], &fused_v[0]]));
            let scalars = |arithmetic| StepScalars {
                beta1,
                beta2: 0.999,
                bias2_sqrt: (1.0 - 0.999f64.powi(step as i32)).sqrt(),
                step_size: 3e-4 / (1.0 - beta1.powi(step as i32)),
                eps: 1e-8,
                arithmetic,
            };
            adam_update(
                &mut fused_p,
                &mut fused_m,
                &mut fused_v,
                &scalars(Arithmetic::Fused),
            );
            adam_update(
                &mut ops_p,
                &mut ops_m,
                &mut ops_v,
                &scalars(Arithmetic::ExactSqrtOps),
            );
            for (what, a, b) in [
                ("parameter", &fused_p[0].1, &ops_p[0].1),
                ("first moment", &fused_m[0], &ops_m[0]),
                ("second moment", &fused_v[0], &ops_v[0]),
            ] {
                let differ = a.ne_tensor(b).sum(Kind::Int64).int64_value(&[]);
                assert_eq!(
                    differ, 0,
                    "{what} differs in {differ} of {n} places at step {step} (beta1 {beta1})"
                );
            }
        }
    }

    #[test]
    fn the_fused_pass_is_pytorchs_adam_with_an_exact_sqrt_bit_for_bit() {
        let _guard = crate::torch_rng_lock();
        if !fused::available() {
            eprintln!("no AVX2/FMA: the fused pass never runs here");
            return;
        }
        // beta1 = 0.9 as Adam has it, and 0.3 for lerp's other branch.
        for beta1 in [0.9, 0.3] {
            adam_steps_match_on_wide_values(beta1);
        }

        // A network's real parameters and gradients take the fused pass, and train
        // to the same weights as the op sequence. Both optimizers get the fused
        // network's gradients: MKL's sgemm may round two copies of one network
        // differently on some CPUs (it did in CI; MKL's results can depend on
        // alignment and on how it splits the work), which is not this test's matter.
        let make = |seed| {
            tch::manual_seed(seed);
            let vs = VarStore::new(Device::Cpu);
            let net = nn::seq()
                .add(nn::linear(vs.root() / "a", 39, 256, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(vs.root() / "b", 256, 64, Default::default()));
            (vs, net)
        };
        let ((vs_fused, net_fused), (vs_ops, _)) = (make(5), make(5));
        let (mut adam_fused, mut adam_ops) = (
            Adam::new(&vs_fused, 1e-3),
            Adam {
                arithmetic: Arithmetic::ExactSqrtOps,
                ..Adam::new(&vs_ops, 1e-3)
            },
        );
        for step in 0..30 {
            tch::manual_seed(50 + step);
            let input = Tensor::randn([128, 39], (Kind::Float, Device::Cpu));
            adam_fused.backward_step(&net_fused.forward(&input).square().mean(Kind::Float));
            // d/dp sum(p * g) = g exactly: the ops network's gradients are the fused one's.
            let same_gradients = adam_fused
                .params
                .iter()
                .zip(&adam_ops.params)
                .map(|((_, fused_p), (_, ops_p))| (ops_p * fused_p.grad()).sum(Kind::Float))
                .fold(
                    Tensor::zeros([], (Kind::Float, Device::Cpu)),
                    |sum, term| sum + term,
                );
            adam_ops.backward_step(&same_gradients);
            if step == 0 {
                for (i, (name, p)) in adam_fused.params.iter().enumerate() {
                    let (m, v) = (&adam_fused.first_moment[i], &adam_fused.second_moment[i]);
                    assert!(fused::applies(&[p, &p.grad(), m, v]), "{name} not fused");
                }
            }
        }
        for (name, a) in vs_fused.variables() {
            assert!(a.equal(&vs_ops.variables()[&name]), "{name} differs");
        }

        // Polyak averaging likewise, on two stores of a small network.
        let store = |seed| {
            tch::manual_seed(seed);
            let vs = VarStore::new(Device::Cpu);
            let _ = nn::linear(vs.root() / "l", 39, 256, Default::default());
            vs
        };
        let online = store(7);
        let (mut fused_t, mut ops_t) = (store(8), store(8));
        for _ in 0..20 {
            soft_update(&mut fused_t, &online, 0.005, true);
            soft_update(&mut ops_t, &online, 0.005, false);
        }
        for (name, t) in fused_t.variables() {
            assert!(t.equal(&ops_t.variables()[&name]), "{name}");
        }
    }

    #[test]
    fn clipping_bounds_the_gradient_norm() {
        let vs = VarStore::new(Device::Cpu);
        let x = vs.root().var_copy("x", &Tensor::from_slice(&[0.0f64, 0.0]));
        let mut adam = Adam::new(&vs, 0.1);
        adam.zero_grad();
        ((&x - 100.0).square().sum(Kind::Double)).backward();
        adam.clip_grad_norm(1.0);
        let norm = x.grad().norm().double_value(&[]);
        assert!((norm - 1.0).abs() < 1e-5, "{norm}");
    }
}
