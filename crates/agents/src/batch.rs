//! The tensor form of a batch of transitions, as the algorithms consume it.
//!
//! Built from plain row-major `f32` slices plus the batch size, channel count
//! and observation side, so the data crate's array `Batch` (and any other
//! source) converts without the data crate knowing about burn;
//! [`TensorBatch::from_data_batch`] is that conversion. Observations are
//! `[B, C, H, H]` with C the view's channels: 2 top-down (depth, holding), 5
//! side (R, G, B, depth, holding), as `Observation::write_channels` and the
//! data crate's batches lay them out.

use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::Batch;

use crate::error::AgentError;
use crate::nets::{ACTION_DIM, OBS_CHANNELS};

/// Plain-array views of B transitions.
#[derive(Debug, Clone, Copy)]
pub struct BatchSlices<'a> {
    /// Observations `[B, C, H, H]`, row-major.
    pub obs: &'a [f32],
    /// Actions in network space `[B, 5]` (p, dx, dy, dz, dθ).
    pub actions: &'a [f32],
    /// Rewards `[B]`.
    pub rewards: &'a [f32],
    /// Next observations `[B, C, H, H]` (the true final observation for a
    /// transition that ended its episode).
    pub next_obs: &'a [f32],
    /// 1.0 where the episode terminated (success) at this transition, else 0.0.
    /// Truncation is *not* termination: a truncated transition bootstraps.
    pub terminated: &'a [f32],
}

/// A batch of transitions on a device.
#[derive(Debug, Clone)]
pub struct TensorBatch {
    /// `[B, C, H, H]`.
    pub obs: Tensor<4>,
    /// `[B, 5]`.
    pub actions: Tensor<2>,
    /// `[B]`.
    pub rewards: Tensor<1>,
    /// `[B, C, H, H]`.
    pub next_obs: Tensor<4>,
    /// `[B]`, 0.0 or 1.0.
    pub terminated: Tensor<1>,
    /// `[B]`, 1.0 where the transition comes from an expert demonstration
    /// (SACfD's behaviour-cloning term is taken on those rows); `None` when
    /// the source did not say.
    pub expert: Option<Tensor<1>>,
}

impl TensorBatch {
    /// Uploads `batch` transitions of side `h` with top-down observations
    /// ([`OBS_CHANNELS`] channels); see [`TensorBatch::from_channel_slices`].
    pub fn from_slices(
        slices: BatchSlices<'_>,
        batch: usize,
        h: usize,
        device: &Device,
    ) -> Result<Self, AgentError> {
        Self::from_channel_slices(slices, batch, OBS_CHANNELS, h, device)
    }

    /// Uploads `batch` transitions of `channels`-channel observations of side
    /// `h`, checking every length and that `terminated` holds only 0 and 1.
    pub fn from_channel_slices(
        slices: BatchSlices<'_>,
        batch: usize,
        channels: usize,
        h: usize,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let obs_len = batch * channels * h * h;
        let check = |what: &str, got: usize, expected: usize| {
            if got == expected {
                Ok(())
            } else {
                Err(AgentError::Shape {
                    what: format!("batch {what}"),
                    expected: format!(
                        "{expected} values ({batch} transitions, C = {channels}, H = {h})"
                    ),
                    got: format!("{got} values"),
                })
            }
        };
        check("obs", slices.obs.len(), obs_len)?;
        check("next_obs", slices.next_obs.len(), obs_len)?;
        check("actions", slices.actions.len(), batch * ACTION_DIM)?;
        check("rewards", slices.rewards.len(), batch)?;
        check("terminated", slices.terminated.len(), batch)?;
        if let Some(bad) = slices.terminated.iter().find(|&&x| x != 0.0 && x != 1.0) {
            return Err(AgentError::Shape {
                what: "batch terminated flag".into(),
                expected: "0.0 or 1.0".into(),
                got: bad.to_string(),
            });
        }
        let obs_shape = [batch, channels, h, h];
        Ok(Self {
            obs: Tensor::from_data(TensorData::new(slices.obs.to_vec(), obs_shape), device),
            actions: Tensor::from_data(
                TensorData::new(slices.actions.to_vec(), [batch, ACTION_DIM]),
                device,
            ),
            rewards: Tensor::from_data(TensorData::new(slices.rewards.to_vec(), [batch]), device),
            next_obs: Tensor::from_data(
                TensorData::new(slices.next_obs.to_vec(), obs_shape),
                device,
            ),
            terminated: Tensor::from_data(
                TensorData::new(slices.terminated.to_vec(), [batch]),
                device,
            ),
            expert: None,
        })
    }

    /// The same batch with one expert flag per transition attached.
    pub fn with_expert(mut self, expert: &[bool]) -> Result<Self, AgentError> {
        let b = self.len();
        if expert.len() != b {
            return Err(AgentError::Shape {
                what: "batch expert flags".into(),
                expected: format!("{b} values (one per transition)"),
                got: format!("{} values", expert.len()),
            });
        }
        let mask: Vec<f32> = expert.iter().map(|&e| f32::from(u8::from(e))).collect();
        let device = self.rewards.device();
        self.expert = Some(Tensor::from_data(TensorData::new(mask, [b]), &device));
        Ok(self)
    }

    /// Uploads a data-crate batch without its expert flags (offline
    /// algorithms ignore them), with the channels of its view.
    pub fn from_data(batch: &Batch, device: &Device) -> Result<Self, AgentError> {
        let terminated: Vec<f32> = batch
            .terminated
            .iter()
            .map(|&t| f32::from(u8::from(t)))
            .collect();
        Self::from_channel_slices(
            BatchSlices {
                obs: &batch.obs,
                actions: &batch.actions,
                rewards: &batch.rewards,
                next_obs: &batch.next_obs,
                terminated: &terminated,
            },
            batch.len(),
            batch.channels(),
            batch.obs_size,
            device,
        )
    }

    /// Uploads a data-crate batch (a replay buffer's sample), its expert flags included.
    pub fn from_data_batch(batch: &Batch, device: &Device) -> Result<Self, AgentError> {
        Self::from_data(batch, device)?.with_expert(&batch.expert)
    }

    /// Number of transitions B.
    pub fn len(&self) -> usize {
        self.rewards.dims()[0]
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Observation side H.
    pub fn obs_size(&self) -> usize {
        self.obs.dims()[2]
    }

    /// Observation channels C (2 top-down, 5 side).
    pub fn channels(&self) -> usize {
        self.obs.dims()[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uploads_and_checks_lengths() {
        let device = Device::flex();
        let (b, h) = (2, 8);
        let obs: Vec<f32> = (0..b * 2 * h * h).map(|i| i as f32).collect();
        let actions = vec![0.5; b * 5];
        let slices = BatchSlices {
            obs: &obs,
            actions: &actions,
            rewards: &[0.0, 1.0],
            next_obs: &obs,
            terminated: &[0.0, 1.0],
        };
        let batch = TensorBatch::from_slices(slices, b, h, &device).unwrap();
        assert_eq!(batch.len(), 2);
        assert_eq!(batch.obs.dims(), [2, 2, 8, 8]);
        let back = batch.obs.clone().into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(back, obs);
        let e = TensorBatch::from_slices(
            BatchSlices {
                actions: &actions[1..],
                ..slices
            },
            b,
            h,
            &device,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("actions") && e.contains("10 values") && e.contains("9"),
            "{e}"
        );
        let e = TensorBatch::from_slices(
            BatchSlices {
                terminated: &[0.0, 0.5],
                ..slices
            },
            b,
            h,
            &device,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("0.5"), "{e}");
        assert!(batch.expert.is_none());
        let e = batch.clone().with_expert(&[true]).unwrap_err().to_string();
        assert!(e.contains("expert flags") && e.contains("2 values"), "{e}");
    }

    #[test]
    fn data_batches_upload_with_their_flags() {
        let device = Device::flex();
        let h = 4;
        let mut data = Batch::with_capacity(h, 3);
        for i in 0..3 {
            data.obs
                .extend((0..2 * h * h).map(|k| (k + i) as f32 * 1e-3));
            data.next_obs
                .extend((0..2 * h * h).map(|k| (k * i) as f32 * 1e-3));
            data.actions.extend([0.1 * i as f32; 5]);
            data.rewards.push(f32::from(u8::from(i == 1)));
            data.terminated.push(i == 1);
            data.truncated.push(i == 2);
            data.expert.push(i != 0);
        }
        let batch = TensorBatch::from_data_batch(&data, &device).unwrap();
        let v = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(v(batch.terminated.clone()), [0.0, 1.0, 0.0]);
        assert_eq!(v(batch.expert.clone().unwrap()), [0.0, 1.0, 1.0]);
        assert_eq!(v(batch.rewards.clone()), data.rewards);
        let next = batch.next_obs.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(next, data.next_obs);
    }

    /// A side-view buffer's batch uploads as `[B, 5, H, H]`, each row the
    /// simulator's own `write_channels` of the observation.
    #[test]
    fn side_view_batches_upload_with_five_channels() {
        use equirl_data::collect::from_sim;
        use equirl_data::{ObsView, ReplayBuffer, Sampler};
        use equirl_sim::{EnvConfig, TaskKind, VecEnv, expert_policy, run_episodes};
        let device = Device::flex();
        let h = 24;
        let env = EnvConfig {
            obs_size: h,
            view: ObsView::Side,
            ..EnvConfig::for_task(TaskKind::BlockInBowl)
        };
        let mut vec_env = VecEnv::new(env.clone(), 1, 1).unwrap();
        let played =
            run_episodes(&mut vec_env, &[2], true, expert_policy(&env, 1), |_, _| {}).unwrap();
        let sim = &played[0];
        let mut buffer = ReplayBuffer::for_view(ObsView::Side, h);
        buffer
            .push_episode(&from_sim(sim, h, None).unwrap(), true)
            .unwrap();
        let indices = Sampler::new(0).indices(buffer.len(), 4).unwrap();
        let data = buffer.gather(&indices).unwrap();
        let batch = TensorBatch::from_data_batch(&data, &device).unwrap();
        assert_eq!(batch.obs.dims(), [4, 5, h, h]);
        assert_eq!(batch.next_obs.dims(), [4, 5, h, h]);
        assert_eq!((batch.channels(), batch.obs_size()), (5, h));
        let obs = batch.obs.into_data().try_to_vec::<f32>().unwrap();
        let next = batch.next_obs.into_data().try_to_vec::<f32>().unwrap();
        let frame = 5 * h * h;
        for (b, &i) in indices.iter().enumerate() {
            let rows = b * frame..(b + 1) * frame;
            assert_eq!(
                obs[rows.clone()],
                sim.observations[i].to_channels(),
                "row {b}"
            );
            assert_eq!(next[rows], sim.observations[i + 1].to_channels());
        }
        // Two-channel slices are not a side-view batch.
        let e = TensorBatch::from_channel_slices(
            BatchSlices {
                obs: &data.obs[..4 * 2 * h * h],
                actions: &data.actions,
                rewards: &data.rewards,
                next_obs: &data.next_obs,
                terminated: &[0.0; 4],
            },
            4,
            5,
            h,
            &device,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("batch obs") && e.contains("C = 5"), "{e}");
    }
}
