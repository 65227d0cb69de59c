//! The MLP's batch-1 path ([`FastMlp`]): its layers as transposed matrix–vector
//! products, each after the first reading only the rows of the inputs its ReLU left
//! nonzero.

use super::kernels::{Dense, relu};
use crate::LearnError;
use crate::model::{Mlp, TransformerConfig};

/// The MLP's batch-1 path: each layer a dense matrix–vector product (ReLU after the hidden ones),
/// every buffer allocated in [`FastMlp::new`].
#[derive(Debug, Clone)]
pub struct FastMlp {
    config: TransformerConfig,
    layers: Vec<Dense>,
    head: Dense,
    a: Vec<f32>,
    b: Vec<f32>,
    /// Indices of a hidden layer's nonzero entries, d.
    nonzero: Vec<usize>,
}

impl FastMlp {
    /// Copies the weights of `model` and allocates the scratch buffers.
    pub fn new(model: &Mlp) -> Result<Self, LearnError> {
        let c = model.config.clone();
        c.validate()?;
        let (d, input) = (c.d_model, c.history * c.feature_dim);
        let layers = model
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| Dense::from(l, if i == 0 { input } else { d }, d, &format!("mlp.{i}")))
            .collect::<Result<Vec<_>, LearnError>>()?;
        let head = Dense::from(&model.head, d, c.horizon * c.control_dim, "mlp.head")?;
        Ok(Self {
            layers,
            head,
            a: vec![0.0; d],
            b: vec![0.0; d],
            nonzero: vec![0; d],
            config: c,
        })
    }

    /// `src`: k × F normalised features; writes H × m normalised controls into `out`.
    /// Allocates nothing.
    ///
    /// # Panics
    /// If `src` is not k·F long or `out` not H·m.
    pub fn predict(&mut self, src: &[f32], out: &mut [f32]) {
        let c = &self.config;
        assert_eq!(
            src.len(),
            c.history * c.feature_dim,
            "FastMlp::predict: `src` must hold k × F features"
        );
        assert_eq!(
            out.len(),
            c.horizon * c.control_dim,
            "FastMlp::predict: `out` must hold H × m controls"
        );
        let (first, rest) = self
            .layers
            .split_first()
            .expect("an MLP has a hidden layer");
        first.apply(src, &mut self.a);
        relu(&mut self.a);
        // After a ReLU about half the inputs are zero: the later layers read only the
        // rows of the others (their weights come from L2, so the rows skipped are the
        // time saved).
        for layer in rest {
            layer
                .w
                .apply_sparse(&layer.b, &self.a, &mut self.b, &mut self.nonzero);
            relu(&mut self.b);
            std::mem::swap(&mut self.a, &mut self.b);
        }
        self.head
            .w
            .apply_sparse(&self.head.b, &self.a, out, &mut self.nonzero);
    }
}
