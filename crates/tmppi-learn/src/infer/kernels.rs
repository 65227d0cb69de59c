//! The numeric kernels of the batch-1 inference path: transposed matrix–vector
//! products (dense, and sparse over a ReLU's nonzero inputs), layer norm, softmax and
//! attention over a buffer of keys and values, on plain `f32` buffers.

use candle_core::{DType, Tensor};
use tmppi::VectorUnit;
use tmppi::simd::{Dispatch, Kernel};

use super::compute;
use crate::LearnError;
use crate::model::LAYER_NORM_EPS;

/// The elements of `t`, after checking it has `len` of them.
fn values(t: &Tensor, len: usize, what: &str) -> Result<Vec<f32>, LearnError> {
    let v = t
        .to_dtype(DType::F32)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(compute)?;
    if v.len() != len {
        return Err(LearnError::Compute(format!(
            "{what}: expected {len} values, found {}",
            v.len()
        )));
    }
    Ok(v)
}

/// Input rows taken together in [`Transposed::apply`].
const BLOCK: usize = 8;

/// The weights of a map `y = W x` (W: `out × inp`) stored transposed: row-major
/// `inp × out`, row i being W's column i. A product is then a sum of scaled contiguous
/// rows, which the loop vectoriser turns into packed multiply–adds along the outputs
/// without reassociating any reduction.
#[derive(Debug, Clone)]
pub(super) struct Transposed {
    wt: Vec<f32>,
    inp: usize,
    out: usize,
}

impl Transposed {
    pub(super) fn zeros(inp: usize, out: usize) -> Self {
        Self {
            wt: vec![0.0; inp * out],
            inp,
            out,
        }
    }

    /// From W row-major (`out × inp`).
    fn from_rows(w: &[f32], inp: usize, out: usize) -> Self {
        Self {
            wt: transpose(w, inp, out),
            inp,
            out,
        }
    }

    #[inline]
    pub(super) fn set(&mut self, i: usize, o: usize, v: f32) {
        self.wt[i * self.out + o] = v;
    }

    /// Sets W[·, i], the weights from input `i` to every output.
    pub(super) fn set_column(&mut self, i: usize, column: &[f32]) {
        self.wt[i * self.out..(i + 1) * self.out].copy_from_slice(column);
    }

    /// `ys[j] = W xs[j] + b` for the tokens `xs[j]` (rows of `inp`) into `ys` (rows of
    /// `out`). Each block of `BLOCK` rows of Wᵀ is applied to every token while it is in
    /// cache.
    pub(super) fn apply(&self, b: &[f32], xs: &[f32], ys: &mut [f32]) {
        Dispatch::new(VectorUnit::default()).run(Apply { w: self, b, xs, ys })
    }

    /// [`Transposed::apply`], inlined into code compiled for the vector unit.
    #[inline(always)]
    fn apply_here(&self, b: &[f32], xs: &[f32], ys: &mut [f32]) {
        let (inp, out) = (self.inp, self.out);
        debug_assert_eq!(b.len(), out);
        debug_assert_eq!(xs.len() % inp, 0);
        debug_assert_eq!(ys.len(), xs.len() / inp * out);
        for y in ys.chunks_exact_mut(out) {
            y.copy_from_slice(b);
        }
        let blocks = inp / BLOCK;
        for (i, wb) in self.wt.chunks_exact(BLOCK * out).enumerate() {
            for (x, y) in xs.chunks_exact(inp).zip(ys.chunks_exact_mut(out)) {
                let xb: &[f32; BLOCK] = x[i * BLOCK..(i + 1) * BLOCK]
                    .try_into()
                    .expect("a block of BLOCK inputs");
                axpy_block(y, xb, wb);
            }
        }
        for (i, w) in self.wt.chunks_exact(out).enumerate().skip(blocks * BLOCK) {
            for (x, y) in xs.chunks_exact(inp).zip(ys.chunks_exact_mut(out)) {
                axpy(y, x[i], w);
            }
        }
    }

    /// `y = W x + b` for one token, reading only the rows of Wᵀ whose input is not zero
    /// (after a ReLU, about half of them), so the skipped rows cost no memory traffic.
    /// `nonzero` is scratch of length `inp`.
    pub(super) fn apply_sparse(&self, b: &[f32], x: &[f32], y: &mut [f32], nonzero: &mut [usize]) {
        Dispatch::new(VectorUnit::default()).run(ApplySparse {
            w: self,
            b,
            x,
            y,
            nonzero,
        })
    }

    /// [`Transposed::apply_sparse`], inlined into code compiled for the vector unit.
    #[inline(always)]
    fn apply_sparse_here(&self, b: &[f32], x: &[f32], y: &mut [f32], nonzero: &mut [usize]) {
        let out = self.out;
        debug_assert_eq!(x.len(), self.inp);
        debug_assert_eq!(y.len(), out);
        let mut n = 0;
        for (i, &v) in x.iter().enumerate() {
            nonzero[n] = i;
            n += usize::from(v != 0.0);
        }
        y.copy_from_slice(b);
        let row = |i: usize| &self.wt[i * out..(i + 1) * out];
        let mut blocks = nonzero[..n].chunks_exact(BLOCK);
        for idx in &mut blocks {
            let idx: &[usize; BLOCK] = idx.try_into().expect("a block of BLOCK indices");
            axpy_rows(y, &idx.map(|i| x[i]), idx.map(row));
        }
        for &i in blocks.remainder() {
            axpy(y, x[i], row(i));
        }
    }
}

/// [`Transposed::apply`] as work for the vector unit.
struct Apply<'a> {
    w: &'a Transposed,
    b: &'a [f32],
    xs: &'a [f32],
    ys: &'a mut [f32],
}

impl Kernel for Apply<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.w.apply_here(self.b, self.xs, self.ys);
    }
}

/// [`Transposed::apply_sparse`] as work for the vector unit.
struct ApplySparse<'a> {
    w: &'a Transposed,
    b: &'a [f32],
    x: &'a [f32],
    y: &'a mut [f32],
    nonzero: &'a mut [usize],
}

impl Kernel for ApplySparse<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.w
            .apply_sparse_here(self.b, self.x, self.y, self.nonzero);
    }
}

/// `y += Σ_r x[r] w_r` for the `BLOCK` consecutive rows `w_r` of `w` (each `y.len()`
/// long).
#[inline(always)]
fn axpy_block(y: &mut [f32], x: &[f32; BLOCK], w: &[f32]) {
    let n = y.len();
    let (w0, w) = w.split_at(n);
    let (w1, w) = w.split_at(n);
    let (w2, w) = w.split_at(n);
    let (w3, w) = w.split_at(n);
    let (w4, w) = w.split_at(n);
    let (w5, w) = w.split_at(n);
    let (w6, w7) = w.split_at(n);
    axpy_rows(y, x, [w0, w1, w2, w3, w4, w5, w6, w7]);
}

/// `y += Σ_r x[r] w[r]` for `BLOCK` rows `w[r]` (each at least `y.len()` long), summed
/// as a balanced tree.
#[inline(always)]
fn axpy_rows(y: &mut [f32], x: &[f32; BLOCK], w: [&[f32]; BLOCK]) {
    let n = y.len();
    let [w0, w1, w2, w3, w4, w5, w6, w7] = w;
    let [x0, x1, x2, x3, x4, x5, x6, x7] = *x;
    let rows = y
        .iter_mut()
        .zip(&w0[..n])
        .zip(&w1[..n])
        .zip(&w2[..n])
        .zip(&w3[..n])
        .zip(&w4[..n])
        .zip(&w5[..n])
        .zip(&w6[..n])
        .zip(&w7[..n]);
    for ((((((((y, a0), a1), a2), a3), a4), a5), a6), a7) in rows {
        *y += ((x0 * a0 + x1 * a1) + (x2 * a2 + x3 * a3))
            + ((x4 * a4 + x5 * a5) + (x6 * a6 + x7 * a7));
    }
}

/// A dense layer `y = W x + b`.
#[derive(Debug, Clone)]
pub(super) struct Dense {
    pub(super) w: Transposed,
    pub(super) b: Vec<f32>,
}

impl Dense {
    /// The weights (row-major `out × inp`) and biases of `l`.
    pub(super) fn parts(
        l: &candle_nn::Linear,
        inp: usize,
        out: usize,
        what: &str,
    ) -> Result<(Vec<f32>, Vec<f32>), LearnError> {
        let w = values(l.weight(), out * inp, &format!("{what}.weight"))?;
        let b = match l.bias() {
            Some(b) => values(b, out, &format!("{what}.bias"))?,
            None => vec![0.0; out],
        };
        Ok((w, b))
    }

    /// Stacks layers with the same input size into one (their outputs concatenated).
    pub(super) fn stack(parts: &[(Vec<f32>, Vec<f32>)], inp: usize) -> Self {
        let w: Vec<f32> = parts.iter().flat_map(|p| p.0.iter().copied()).collect();
        let b: Vec<f32> = parts.iter().flat_map(|p| p.1.iter().copied()).collect();
        Self {
            w: Transposed::from_rows(&w, inp, b.len()),
            b,
        }
    }

    pub(super) fn from(
        l: &candle_nn::Linear,
        inp: usize,
        out: usize,
        what: &str,
    ) -> Result<Self, LearnError> {
        Ok(Self::stack(&[Self::parts(l, inp, out, what)?], inp))
    }

    /// `ys[j] = W xs[j] + b` for the tokens `xs[j]` (rows of `inp`) into `ys` (rows of
    /// `out`).
    pub(super) fn apply(&self, xs: &[f32], ys: &mut [f32]) {
        self.w.apply(&self.b, xs, ys);
    }
}

/// `y += a · x`.
#[inline(always)]
pub(super) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// W (row-major `out × inp`) transposed.
pub(super) fn transpose(w: &[f32], inp: usize, out: usize) -> Vec<f32> {
    let mut t = vec![0.0; inp * out];
    for (o, row) in w.chunks_exact(inp).enumerate() {
        for (i, &v) in row.iter().enumerate() {
            t[i * out + o] = v;
        }
    }
    t
}

/// `a · b`, with four partial sums.
#[inline]
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let n = a.len() / 4 * 4;
    let mut acc = [0.0f32; 4];
    for (x, y) in a[..n].chunks_exact(4).zip(b[..n].chunks_exact(4)) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f32 = a[n..].iter().zip(&b[n..]).map(|(x, y)| x * y).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

pub(super) fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// `x ← x + r`.
pub(super) fn add(x: &mut [f32], r: &[f32]) {
    for (a, b) in x.iter_mut().zip(r) {
        *a += b;
    }
}

/// A layer norm's affine part.
#[derive(Debug, Clone)]
pub(super) struct Norm {
    gain: Vec<f32>,
    bias: Vec<f32>,
}

impl Norm {
    pub(super) fn from(n: &candle_nn::LayerNorm, d: usize, what: &str) -> Result<Self, LearnError> {
        let gain = values(n.weight(), d, &format!("{what}.weight"))?;
        let bias = match n.bias() {
            Some(b) => values(b, d, &format!("{what}.bias"))?,
            None => vec![0.0; d],
        };
        Ok(Self { gain, bias })
    }

    /// Normalises every row of `x` (rows of `d`) in place, with the biased variance.
    pub(super) fn apply(&self, x: &mut [f32]) {
        let d = self.gain.len();
        let inv_d = 1.0 / d as f32;
        for row in x.chunks_exact_mut(d) {
            let mean = row.iter().sum::<f32>() * inv_d;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() * inv_d;
            let inv_std = 1.0 / (var + LAYER_NORM_EPS as f32).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gain).zip(&self.bias) {
                *v = (*v - mean) * inv_std * g + b;
            }
        }
    }
}

/// Softmax of `s` in place, with the maximum subtracted first.
pub(super) fn softmax(s: &mut [f32]) {
    let max = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for v in s.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in s.iter_mut() {
        *v *= inv;
    }
}

/// Where the keys and values of `n` tokens lie in a buffer of rows.
pub(super) struct KeyValues<'a> {
    pub(super) rows: &'a [f32],
    pub(super) stride: usize,
    pub(super) key: usize,
    pub(super) value: usize,
    pub(super) n: usize,
}

/// Multi-head attention of one query `q` (length d) over `kv`: for each head,
/// softmax(q_h · k_h / √dh) over the tokens, then the weighted sum of the v_h into `ctx`.
pub(super) fn attend(q: &[f32], kv: &KeyValues, heads: usize, scores: &mut [f32], ctx: &mut [f32]) {
    let d = q.len();
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let scores = &mut scores[..kv.n];
    for h in 0..heads {
        let qh = &q[h * dh..(h + 1) * dh];
        for (j, s) in scores.iter_mut().enumerate() {
            let k = kv.key + j * kv.stride + h * dh;
            *s = dot(qh, &kv.rows[k..k + dh]) * scale;
        }
        softmax(scores);
        let ch = &mut ctx[h * dh..(h + 1) * dh];
        ch.fill(0.0);
        for (j, &w) in scores.iter().enumerate() {
            let v = kv.value + j * kv.stride + h * dh;
            for (c, x) in ch.iter_mut().zip(&kv.rows[v..v + dh]) {
                *c += w * x;
            }
        }
    }
}
