//! Network building blocks shared by the codebook and the RL networks.

use tch::nn;

/// MAQ's MLP: Linear(input -> hidden), ReLU, Linear(hidden -> hidden), ReLU,
/// Linear(hidden -> output), no output activation. Layers are named `0`, `2`, `4`
/// under `path`, as PyTorch names an `nn.Sequential`'s.
pub fn mlp(path: nn::Path, input: usize, hidden: usize, output: usize) -> nn::Sequential {
    let linear = |name: &str, i: usize, o: usize| {
        nn::linear(&path / name, i as i64, o as i64, Default::default())
    };
    nn::seq()
        .add(linear("0", input, hidden))
        .add_fn(|x| x.relu())
        .add(linear("2", hidden, hidden))
        .add_fn(|x| x.relu())
        .add(linear("4", hidden, output))
}
