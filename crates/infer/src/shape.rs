//! [`NetShape`]: what the run directory needs to know of a network's shape.

use std::fmt::Debug;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::Result;

/// The shape of a network as `config.json` records it.
pub trait NetShape: Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync {
    /// Number of classes of the output.
    fn q(&self) -> usize;
    /// A shape that cannot be built, as a message for the user.
    fn check(&self) -> Result<()>;
    /// Multiply-adds per point of one forward pass, where known (for the
    /// matmul-rate fraction).
    fn macs_per_point(&self) -> Option<u64>;
    /// The command that makes such runs, for "is this a ... run" messages.
    const COMMAND: &'static str;
    /// Whether the untrained network is already a sound answer (P²Net's
    /// residual head: the segmenter's own scores), which the engine then
    /// validates before the first epoch and keeps as `best.safetensors`
    /// until an epoch beats it on validation.
    fn initial_is_baseline(&self) -> bool {
        false
    }
}
