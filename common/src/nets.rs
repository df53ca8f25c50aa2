//! Network building blocks shared by the codebook and the RL networks.

use tch::nn;

use crate::config::NetworkInit;

/// MAQ's MLP: Linear(input -> hidden), ReLU, Linear(hidden -> hidden), ReLU,
/// Linear(hidden -> output), no output activation; with `layer_norm`, a
/// LayerNorm after each hidden Linear (reference RLPD's critics). Layers are
/// named `0`, `2`, `4` under `path`, as PyTorch names an `nn.Sequential`'s, and
/// the LayerNorms `ln0`, `ln2`.
pub fn mlp(
    path: nn::Path,
    input: usize,
    hidden: usize,
    output: usize,
    layer_norm: bool,
) -> nn::Sequential {
    let (i, h, o) = (input as i64, hidden as i64, output as i64);
    let mut seq = nn::seq().add(nn::linear(&path / "0", i, h, Default::default()));
    if layer_norm {
        seq = seq.add(nn::layer_norm(&path / "ln0", vec![h], Default::default()));
    }
    seq = seq
        .add_fn(|x| x.relu())
        .add(nn::linear(&path / "2", h, h, Default::default()));
    if layer_norm {
        seq = seq.add(nn::layer_norm(&path / "ln2", vec![h], Default::default()));
    }
    seq.add_fn(|x| x.relu())
        .add(nn::linear(&path / "4", h, o, Default::default()))
}

/// Redraws the weight of every linear layer in `vs` (its 2-D `*weight`
/// variables, in name order, from libtorch's generator) as `init` says. Biases
/// are U(-1/sqrt(fan_in), 1/sqrt(fan_in)) under both, so they are left as built.
pub fn initialise(vs: &nn::VarStore, init: NetworkInit) {
    if init == NetworkInit::Tch {
        return; // what `nn::linear` drew already
    }
    let mut weights: Vec<(String, tch::Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(name, t)| name.ends_with("weight") && t.dim() == 2)
        .collect();
    weights.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (_, mut w) in weights {
            // PyTorch's kaiming_uniform_(a = sqrt(5)): bound 1/sqrt(fan_in).
            let bound = 1.0 / (w.size()[1] as f64).sqrt();
            let _ = w.uniform_(-bound, bound);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The largest |weight| and |bias| of the first layer (fan_in 100).
    fn first_layer_bounds(init: NetworkInit) -> (f64, f64) {
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = mlp(vs.root(), 100, 400, 3, false);
        initialise(&vs, init);
        let vars = vs.variables();
        let largest = |name: &str| {
            vars[name]
                .abs()
                .max()
                .to_kind(Kind::Double)
                .double_value(&[])
        };
        (largest("0.weight"), largest("0.bias"))
    }

    #[test]
    fn pytorch_init_bounds_weights_by_one_over_root_fan_in() {
        // fan_in 100: PyTorch's bound 0.1, tch's sqrt(6/100) = 0.245.
        let (w, b) = first_layer_bounds(NetworkInit::Pytorch);
        assert!(w <= 0.1 && w > 0.09, "{w}");
        assert!(b <= 0.1 && b > 0.09, "{b}");
        let (w, _) = first_layer_bounds(NetworkInit::Tch);
        assert!(w > 0.2 && w <= 0.245, "{w}");
    }
}
