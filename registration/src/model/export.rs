//! A batch's model input and the model's descriptors as named tensors, so that code
//! outside the toolkit (PyTorch, `registration/reference/load_checkpoint.py`) can run a
//! checkpoint on exactly the input the toolkit built and compare descriptors.
//!
//! Names (indices are i64, the shadow index is one past the last support; values f32):
//! - `image` `[views, 3, side, side]`;
//! - `conv.{l}.index` / `.relative` / `.count`: layer `l`'s convolution neighbourhood,
//!   `[queries, k]`, `[queries, k, 3]` (metres), `[queries]`; `pool.{l}.*` the strided
//!   neighbourhood from layer `l` to `l + 1`;
//! - `upsample.{l}` `[points of layer l]`: each point's nearest point of layer `l + 1`;
//! - `p2i.{l}` `[views * side_l²]` and `i2p.{l}.index` `[points of layer l, K]`: the
//!   fusion indices of image level `l`;
//! - `descriptors` `[views * side², feature_dim]` when given.

use field::tensor::from_host;
use tch::{Device, Tensor};

use super::input::{ModelInput, Neighbourhood};

fn index(values: &[i64], shape: &[i64]) -> Tensor {
    Tensor::from_slice(values).reshape(shape)
}

fn hood(out: &mut Vec<(String, Tensor)>, prefix: &str, h: &Neighbourhood) {
    let n = &h.neighbours;
    let (q, k) = (n.queries as i64, n.k as i64);
    out.push((format!("{prefix}.index"), index(&n.index, &[q, k])));
    out.push((
        format!("{prefix}.relative"),
        from_host(&h.relative, &[n.queries, n.k, 3], Device::Cpu),
    ));
    let count: Vec<i64> = n.count.iter().map(|&c| i64::from(c)).collect();
    out.push((format!("{prefix}.count"), index(&count, &[q])));
}

/// `input` (and `descriptors`, `[views * side², dim]`) as named CPU tensors.
pub fn named_tensors(input: &ModelInput, descriptors: Option<&Tensor>) -> Vec<(String, Tensor)> {
    let s = input.side;
    let mut out = vec![(
        "image".to_string(),
        from_host(&input.image, &[input.views, 3, s, s], Device::Cpu),
    )];
    for (l, h) in input.conv.iter().enumerate() {
        hood(&mut out, &format!("conv.{l}"), h);
    }
    for (l, h) in input.pool.iter().enumerate() {
        hood(&mut out, &format!("pool.{l}"), h);
    }
    for (l, u) in input.upsample.iter().enumerate() {
        out.push((format!("upsample.{l}"), index(u, &[u.len() as i64])));
    }
    for (l, p) in input.p2i.iter().enumerate() {
        out.push((format!("p2i.{l}"), index(p, &[p.len() as i64])));
    }
    for (l, n) in input.i2p.iter().enumerate() {
        out.push((
            format!("i2p.{l}.index"),
            index(&n.index, &[n.queries as i64, n.k as i64]),
        ));
    }
    if let Some(d) = descriptors {
        out.push(("descriptors".into(), d.detach().to_device(Device::Cpu)));
    }
    out
}
