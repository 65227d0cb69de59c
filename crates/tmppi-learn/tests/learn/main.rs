//! Integration tests of tmppi-learn: collection and datasets, the model, training.

mod collect;
mod model;
