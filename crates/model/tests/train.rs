//! A short real training run: the loss falls, checkpoints and the best model are written, resume continues.

use candle_core::{Device, Tensor};
use pointclean_model::train::{train, Event, Example, ExampleSource, TrainOptions};
use pointclean_model::{Config, Head, ModelFile, Stage, TrainingInfo};
use pointclean_spatial::SplitMix64;

/// Noisy planes z = 0 (denoising) with 20% uniform outliers above and below (labels).
struct Planes {
    count: usize,
    seed: u64,
}

impl ExampleSource for Planes {
    fn len(&self) -> usize {
        self.count
    }
    fn example(&self, epoch: usize, i: usize) -> Example {
        let mut r = SplitMix64::new(self.seed ^ ((epoch as u64) << 20) ^ i as u64);
        let n = 1500;
        let clean: Vec<[f64; 3]> = (0..n).map(|_| [r.uniform(), r.uniform(), 0.0]).collect();
        let mut labels = vec![false; n];
        let noisy: Vec<[f64; 3]> = clean
            .iter()
            .enumerate()
            .map(|(j, p)| {
                if j % 5 == 0 {
                    labels[j] = true;
                    [p[0], p[1], (r.uniform() - 0.5) * 0.6]
                } else {
                    [p[0], p[1], (r.uniform() - 0.5) * 0.02]
                }
            })
            .collect();
        Example {
            noisy,
            clean: Some(clean),
            labels: Some(labels),
            radius: 0.08,
        }
    }
}

#[test]
fn training_lowers_the_loss_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    for (stage, head) in [(Stage::Denoise, Head::Center), (Stage::Outliers, Head::Dense)] {
        let out = tmp.path().join(format!("{stage:?}-{head:?}"));
        let config = Config::tiny(stage, head);
        let options = TrainOptions {
            epochs: 4,
            batch: 32,
            patches_per_example: 128,
            optimizer: pointclean_model::train::OptimizerKind::Adamw {
                lr: 5e-3,
                weight_decay: 0.0,
            },
            ..Default::default()
        };
        let info = TrainingInfo {
            data: vec!["planes".into()],
            radius: "absolute:0.08".into(),
            ..Default::default()
        };
        let mut epochs = Vec::new();
        let summary = train(
            &config,
            &Planes { count: 4, seed: 1 },
            &Planes { count: 1, seed: 99 },
            &options,
            info.clone(),
            &out,
            false,
            &mut |e| {
                if let Event::Epoch { validation_loss, .. } = e {
                    epochs.push(validation_loss)
                }
            },
        )
        .unwrap();
        assert_eq!(summary.epochs, 4);
        assert!(
            summary.history.last().unwrap().1 < 0.7 * summary.history[0].1,
            "{stage:?} {head:?}: {:?}",
            summary.history
        );
        assert!(out.join("checkpoint.safetensors").exists() && out.join("state.json").exists());
        let (net, file) = ModelFile::load(&summary.model, &Device::Cpu).unwrap();
        assert_eq!(file.config, config);
        assert_eq!(file.training.data, vec!["planes".to_string()]);
        let x = Tensor::zeros((2, config.points, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        net.forward_t(&x, false).unwrap();
        // Resume for two more epochs: the history continues.
        let more = TrainOptions {
            epochs: 6,
            ..options.clone()
        };
        let resumed = train(
            &config,
            &Planes { count: 4, seed: 1 },
            &Planes { count: 1, seed: 99 },
            &more,
            info,
            &out,
            true,
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(resumed.epochs, 6);
        assert_eq!(resumed.history.len(), 6);
        assert_eq!(resumed.history[..4], summary.history[..]);
    }
}
