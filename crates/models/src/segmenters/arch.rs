//! Architecture choice, frame preparation, the network of either kind and
//! its weights.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::engine::rundir::{self, NetShape, RunConfig};
use crate::segmenters::nets::{
    IN_CHANNELS, Pn2Geometry, PointNet, PointNet2, PointNet2Config, PointNetConfig,
};
use crate::{ModelError, Result};

/// Which network, with its shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "arch")]
pub enum ArchConfig {
    #[serde(rename = "pointnet")]
    PointNet(PointNetConfig),
    #[serde(rename = "pointnet2")]
    PointNet2(PointNet2Config),
}

impl ArchConfig {
    pub fn name(&self) -> &'static str {
        match self {
            ArchConfig::PointNet(_) => "pointnet",
            ArchConfig::PointNet2(_) => "pointnet2",
        }
    }

    /// The original PointNet segmentation network.
    pub fn pointnet(q: usize) -> ArchConfig {
        ArchConfig::PointNet(PointNetConfig::paper(q))
    }

    /// The PointNet++ SSG network of [`PointNet2Config::paper`].
    pub fn pointnet2(q: usize) -> ArchConfig {
        ArchConfig::PointNet2(PointNet2Config::paper(q))
    }

    /// A PointNet for CPU budgets: every width a quarter of the original
    /// (`p2net train-base --width 0.25`). With 8,192 points per step an
    /// epoch of 60 simulated frames takes about 10 s on 2 cores.
    pub fn pointnet_small(q: usize) -> ArchConfig {
        ArchConfig::PointNet(PointNetConfig::paper(q).scaled(0.25))
    }

    /// A PointNet++ for CPU budgets: the 3 finest levels, half the widths, a
    /// quarter of the centroids (`--levels 3 --width 0.5 --npoint-scale
    /// 0.25`). With 8,192 points per step an epoch of 60 simulated frames
    /// takes about 13 s on 2 cores.
    pub fn pointnet2_small(q: usize) -> ArchConfig {
        ArchConfig::PointNet2(
            PointNet2Config::paper(q)
                .with_levels(3)
                .scaled(0.5)
                .with_npoint_scale(0.25),
        )
    }

    pub fn q(&self) -> usize {
        match self {
            ArchConfig::PointNet(c) => c.q,
            ArchConfig::PointNet2(c) => c.q,
        }
    }

    pub fn validate(&self) -> Result<()> {
        match self {
            ArchConfig::PointNet(c) => c.validate(),
            ArchConfig::PointNet2(c) => c.validate(),
        }
        .map_err(ModelError::Input)
    }

    /// The network input of the points of one frame: `[n, 4]` rows of
    /// `x, y, z, remission`, and for PointNet++ its sampling and grouping.
    pub fn prepare(&self, xyz: &[[f32; 3]], remission: &[f32]) -> Prepared {
        assert_eq!(xyz.len(), remission.len());
        let mut input = Vec::with_capacity(xyz.len() * IN_CHANNELS);
        for (p, r) in xyz.iter().zip(remission) {
            input.extend([p[0], p[1], p[2], *r]);
        }
        let geometry = match self {
            ArchConfig::PointNet(_) => None,
            ArchConfig::PointNet2(c) => Some(Pn2Geometry::build(c, xyz)),
        };
        Prepared {
            n: xyz.len(),
            input,
            geometry,
        }
    }

    /// A freshly initialised network, drawn from a ChaCha8 stream seeded
    /// with `seed` (see [`crate::layers::seeded_linear`]).
    pub fn init(&self, device: &Device, seed: u64) -> Net {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        match self {
            ArchConfig::PointNet(c) => Net::PointNet(PointNet::new(c, &mut rng, device)),
            ArchConfig::PointNet2(c) => Net::PointNet2(PointNet2::new(c, &mut rng, device)),
        }
    }
}

/// One frame made ready for the network.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub n: usize,
    /// Row-major `n x 4`.
    pub input: Vec<f32>,
    pub geometry: Option<Pn2Geometry>,
}

/// A network of either architecture.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Net {
    PointNet(PointNet),
    PointNet2(PointNet2),
}

impl Net {
    /// Logits `[n, q]`. BatchNorm uses batch statistics on an autodiff
    /// device and the running ones otherwise.
    pub fn forward(&self, p: &Prepared, device: &Device) -> Tensor<2> {
        let x =
            Tensor::<2>::from_data(TensorData::new(p.input.clone(), [p.n, IN_CHANNELS]), device);
        match self {
            Net::PointNet(m) => m.forward(x),
            Net::PointNet2(m) => m.forward(
                x,
                p.geometry
                    .as_ref()
                    .expect("PointNet++ input prepared without geometry"),
            ),
        }
    }

    /// Without autodiff, for inference.
    pub fn valid(&self) -> Net {
        match self {
            Net::PointNet(m) => Net::PointNet(m.valid()),
            Net::PointNet2(m) => Net::PointNet2(m.valid()),
        }
    }

    pub fn num_params(&self) -> usize {
        match self {
            Net::PointNet(m) => m.num_params(),
            Net::PointNet2(m) => m.num_params(),
        }
    }

    pub(crate) fn step(self, optim: &mut ModuleOptimizer, lr: f64, grads: Gradients) -> Net {
        match self {
            Net::PointNet(m) => {
                let g = GradientsParams::from_grads(grads, &m);
                Net::PointNet(optim.step(lr, m, g))
            }
            Net::PointNet2(m) => {
                let g = GradientsParams::from_grads(grads, &m);
                Net::PointNet2(optim.step(lr, m, g))
            }
        }
    }

    /// Weights as safetensors bytes.
    pub fn to_safetensors(&self) -> std::result::Result<Vec<u8>, String> {
        match self {
            Net::PointNet(m) => rundir::module_to_safetensors(m),
            Net::PointNet2(m) => rundir::module_to_safetensors(m),
        }
    }

    /// A network of shape `arch` with the weights of safetensors bytes;
    /// every parameter must be there and fit.
    pub fn from_safetensors(
        arch: &ArchConfig,
        bytes: Vec<u8>,
        device: &Device,
    ) -> std::result::Result<Net, String> {
        let mut net = arch.init(device, 0);
        match &mut net {
            Net::PointNet(m) => rundir::module_from_safetensors(m, bytes)?,
            Net::PointNet2(m) => rundir::module_from_safetensors(m, bytes)?,
        }
        Ok(net)
    }

    pub(crate) fn state_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        match self {
            Net::PointNet(m) => rundir::module_state_bytes(m),
            Net::PointNet2(m) => rundir::module_state_bytes(m),
        }
    }

    pub(crate) fn load_state(self, bytes: Vec<u8>) -> std::result::Result<Net, String> {
        Ok(match self {
            Net::PointNet(m) => Net::PointNet(rundir::module_load_state(m, bytes)?),
            Net::PointNet2(m) => Net::PointNet2(rundir::module_load_state(m, bytes)?),
        })
    }
}

/// A base-segmenter run's configuration (`RUN/config.json`).
pub type SegRunConfig = RunConfig<ArchConfig>;

impl NetShape for ArchConfig {
    const COMMAND: &'static str = "train-base";
    fn q(&self) -> usize {
        ArchConfig::q(self)
    }
    fn check(&self) -> Result<()> {
        self.validate()
    }
    fn macs_per_point(&self) -> Option<u64> {
        match self {
            ArchConfig::PointNet(c) => Some(c.macs_per_point()),
            // Its grouped MLPs run on more rows than the frame has points.
            ArchConfig::PointNet2(_) => None,
        }
    }
}

/// `RUN/config.json` of a `p2net train-base` run.
pub fn load_run_config(run_dir: &Path) -> Result<SegRunConfig> {
    rundir::load_config::<ArchConfig>(run_dir)
}

pub(crate) fn load_weights(arch: &ArchConfig, path: &Path, device: &Device) -> Result<Net> {
    if !path.is_file() {
        return Err(ModelError::not_found(path, "weights not found"));
    }
    let bytes = p2net_kitti::read_file(path)?;
    p2net_kitti::parse_safetensors_header(path, &bytes)?;
    Net::from_safetensors(arch, bytes, device).map_err(|e| ModelError::bad_format(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segmenters::nets::SaLevel;

    fn host(t: Tensor<2>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    }

    #[test]
    fn safetensors_round_trip_gives_identical_outputs() {
        let device = Device::flex();
        let ad = device.clone().autodiff();
        let pts: Vec<[f32; 3]> = (0..300)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 10.0, t.cos() * 8.0, (t * 0.1).sin()]
            })
            .collect();
        let rem: Vec<f32> = (0..300).map(|i| (i % 7) as f32 / 7.0).collect();
        let archs = [
            ArchConfig::PointNet(PointNetConfig::paper(5).scaled(0.125)),
            ArchConfig::PointNet2(PointNet2Config {
                q: 5,
                levels: vec![SaLevel {
                    npoint: 40,
                    radius: 3.0,
                    nsample: 8,
                    mlp: vec![8, 16],
                }],
                fp: vec![vec![16]],
                head: vec![8],
            }),
        ];
        for arch in archs {
            let p = arch.prepare(&pts, &rem);
            // One training-mode forward moves the BatchNorm running stats
            // away from their initial values.
            let net = arch.init(&ad, 3);
            let _ = net.forward(&p, &ad);
            let valid = net.valid();
            let bytes = valid.to_safetensors().unwrap();
            let back = Net::from_safetensors(&arch, bytes, &device).unwrap();
            let a = host(valid.forward(&p, &device));
            let b = host(back.forward(&p, &device));
            assert_eq!(a.len(), 300 * 5);
            assert_eq!(a, b, "{}", arch.name());
            // Training state bytes round trip too.
            let state = valid.state_bytes().unwrap();
            let again = arch.init(&device, 4).load_state(state).unwrap();
            assert_eq!(a, host(again.forward(&p, &device)));
            // A fresh network differs.
            let fresh = arch.init(&device, 5);
            assert_ne!(a, host(fresh.forward(&p, &device)));
            // Wrong shape is refused.
            let wrong = match &arch {
                ArchConfig::PointNet(c) => ArchConfig::PointNet(c.scaled(2.0)),
                ArchConfig::PointNet2(c) => ArchConfig::PointNet2(c.scaled(2.0)),
            };
            assert!(
                Net::from_safetensors(&wrong, valid.to_safetensors().unwrap(), &device).is_err()
            );
        }
    }
}
