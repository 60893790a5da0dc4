//! Deep Q-learning over a discrete action space (paradigm D) in burn: a
//! 2-hidden-layer MLP Q-network, a replay buffer, a target network copied
//! every `target_every` updates, the Huber loss on the temporal-difference
//! error, and epsilon-greedy acting with a linear decay.
//!
//! In the kitchen an episode is one action (one affordance executed from
//! the reset scene), so every transition is terminal and the target is the
//! reward itself; the bootstrapped target is kept for multi-step use.

use std::collections::VecDeque;

use burn::module::Module;
use burn::nn::loss::{HuberLossConfig, Reduction};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// The Q-network: state -> one value per action.
#[derive(Module, Debug)]
pub struct QNet {
    l1: Linear,
    l2: Linear,
    out: Linear,
}

impl QNet {
    /// A network for `inputs` state features and `actions` actions.
    pub fn new(inputs: usize, hidden: usize, actions: usize, device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(inputs, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            out: LinearConfig::new(hidden, actions).init(device),
        }
    }

    /// Q-values `[batch, actions]` of states `[batch, inputs]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out
            .forward(relu(self.l2.forward(relu(self.l1.forward(x)))))
    }
}

/// DQN settings.
#[derive(Clone, Debug, Serialize)]
pub struct DqnConfig {
    /// Hidden width of both layers.
    pub hidden: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Discount.
    pub gamma: f32,
    /// Minibatch size.
    pub batch: usize,
    /// Replay buffer capacity (oldest dropped first).
    pub buffer: usize,
    /// Updates between copies of the Q-network into the target network.
    pub target_every: usize,
    /// Exploration rate at the first step.
    pub eps_start: f64,
    /// Exploration rate after `eps_steps` steps and from then on.
    pub eps_end: f64,
    /// Steps of the linear decay.
    pub eps_steps: usize,
    /// Huber loss threshold.
    pub huber_delta: f32,
    /// Seed of the initial weights, exploration and minibatches.
    pub seed: u64,
}

impl Default for DqnConfig {
    /// Small-problem settings: the kitchen gives a few hundred transitions,
    /// not d3rlpy's millions, so updates are frequent and the target copied often.
    fn default() -> Self {
        Self {
            hidden: 64,
            lr: 1e-3,
            gamma: 0.99,
            batch: 32,
            buffer: 10_000,
            target_every: 20,
            eps_start: 1.0,
            eps_end: 0.1,
            eps_steps: 60,
            huber_delta: 1.0,
            seed: 0,
        }
    }
}

impl DqnConfig {
    /// The defaults for a run of `episodes` one-step episodes: exploration
    /// decays over the first three quarters of them.
    pub fn for_episodes(episodes: u64) -> Self {
        Self {
            eps_steps: (episodes as usize * 3 / 4).max(1),
            ..Self::default()
        }
    }
}

/// One stored step.
#[derive(Clone, Debug, PartialEq)]
#[allow(missing_docs)]
pub struct Transition {
    /// State features.
    pub state: Vec<f32>,
    /// Action index.
    pub action: usize,
    pub reward: f32,
    /// Next state's features.
    pub next: Vec<f32>,
    /// Whether the episode ended with it (no bootstrap).
    pub done: bool,
}

/// A DQN agent.
pub struct Dqn {
    cfg: DqnConfig,
    inputs: usize,
    actions: usize,
    device: Device,
    q: QNet,
    target: QNet,
    optim: ModuleOptimizer,
    replay: VecDeque<Transition>,
    rng: ChaCha8Rng,
    steps: usize,
    updates: usize,
}

impl Dqn {
    /// A fresh agent on the CPU.
    pub fn new(inputs: usize, actions: usize, cfg: DqnConfig) -> Self {
        let device = Device::flex().autodiff();
        device.seed(cfg.seed);
        let q = QNet::new(inputs, cfg.hidden, actions, &device);
        Self {
            target: q.clone(),
            q,
            optim: AdamConfig::new().init(),
            replay: VecDeque::with_capacity(cfg.buffer.min(4096)),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd9),
            device,
            inputs,
            actions,
            steps: 0,
            updates: 0,
            cfg,
        }
    }

    /// The exploration rate now.
    pub fn epsilon(&self) -> f64 {
        let t = (self.steps as f64 / self.cfg.eps_steps.max(1) as f64).min(1.0);
        self.cfg.eps_start + (self.cfg.eps_end - self.cfg.eps_start) * t
    }

    fn states(&self, rows: &[&[f32]]) -> Tensor<2> {
        let data: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        Tensor::from_data(
            TensorData::new(data, [rows.len(), self.inputs]),
            &self.device,
        )
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }

    /// Q-values of one state.
    pub fn q_values(&self, state: &[f32]) -> Vec<f32> {
        Self::values(self.q.forward(self.states(&[state])).detach())
    }

    /// The greedy action (lowest index among ties).
    pub fn greedy(&self, state: &[f32]) -> usize {
        argmax(&self.q_values(state))
    }

    /// An epsilon-greedy action; counts a step of the decay.
    pub fn act(&mut self, state: &[f32]) -> usize {
        let eps = self.epsilon();
        self.steps += 1;
        if self.rng.random_bool(eps.clamp(0.0, 1.0)) {
            self.rng.random_range(0..self.actions)
        } else {
            self.greedy(state)
        }
    }

    /// Stores a transition (the oldest goes when the buffer is full).
    pub fn remember(&mut self, t: Transition) {
        if self.replay.len() >= self.cfg.buffer.max(1) {
            self.replay.pop_front();
        }
        self.replay.push_back(t);
    }

    /// One minibatch update; `None` while the buffer holds nothing.
    /// Returns the loss.
    pub fn update(&mut self) -> Option<f64> {
        if self.replay.is_empty() {
            return None;
        }
        let idx: Vec<usize> = (0..self.replay.len()).collect();
        let picks: Vec<&Transition> = (0..self.cfg.batch.max(1))
            .filter_map(|_| idx.choose(&mut self.rng).map(|&i| &self.replay[i]))
            .collect();
        let b = picks.len();
        let next: Vec<&[f32]> = picks.iter().map(|t| t.next.as_slice()).collect();
        let next_q = Self::values(self.target.forward(self.states(&next)).detach());
        let mut target = vec![0f32; b];
        let mut mask = vec![0f32; b * self.actions];
        for (i, t) in picks.iter().enumerate() {
            let best = next_q[i * self.actions..(i + 1) * self.actions]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max);
            target[i] = t.reward + if t.done { 0.0 } else { self.cfg.gamma * best };
            mask[i * self.actions + t.action.min(self.actions - 1)] = 1.0;
        }
        let states: Vec<&[f32]> = picks.iter().map(|t| t.state.as_slice()).collect();
        let q = self.q.forward(self.states(&states));
        let mask = Tensor::<2>::from_data(TensorData::new(mask, [b, self.actions]), &self.device);
        let chosen = (q * mask).sum_dim(1);
        let target = Tensor::<2>::from_data(TensorData::new(target, [b, 1]), &self.device);
        let loss = HuberLossConfig::new(self.cfg.huber_delta).init().forward(
            chosen,
            target,
            Reduction::Mean,
        );
        let lv = Self::values(loss.clone().reshape([1, 1]).detach())
            .first()
            .copied()
            .unwrap_or(f32::NAN) as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &self.q);
        self.q = self.optim.step(self.cfg.lr, self.q.clone(), grads);
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.target_every.max(1)) {
            self.target = self.q.clone();
        }
        Some(lv)
    }
}

/// Index of the largest value (the first among ties; 0 for an empty slice).
pub fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &x)| {
            if x > bv { (i, x) } else { (bi, bv) }
        })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dqn_learns_a_two_armed_bandit() {
        // Arm 1 pays 1, arm 0 pays 0.2: the greedy arm must become 1, and its
        // value approach 1.
        let cfg = DqnConfig {
            eps_steps: 40,
            seed: 3,
            ..DqnConfig::default()
        };
        let mut agent = Dqn::new(4, 2, cfg);
        let s = vec![1.0, 0.5, -0.5, 0.0];
        let mut pulls = [0usize; 2];
        for _ in 0..150 {
            let a = agent.act(&s);
            pulls[a] += 1;
            let reward = if a == 1 { 1.0 } else { 0.2 };
            agent.remember(Transition {
                state: s.clone(),
                action: a,
                reward,
                next: s.clone(),
                done: true,
            });
            agent.update();
        }
        let q = agent.q_values(&s);
        assert_eq!(agent.greedy(&s), 1, "{q:?}");
        assert!(
            (q[1] - 1.0).abs() < 0.15 && (q[0] - 0.2).abs() < 0.25,
            "{q:?}"
        );
        // Exploration decayed: the better arm was pulled most.
        assert!(pulls[1] > pulls[0] * 2, "{pulls:?}");
        assert!((agent.epsilon() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_bootstrapped_target_discounts_the_next_value() {
        // A two-step chain: s0 --a0--> s1 (reward 0), s1 --a0--> end (reward 1).
        let cfg = DqnConfig {
            gamma: 0.5,
            seed: 1,
            ..DqnConfig::default()
        };
        let mut agent = Dqn::new(2, 1, cfg);
        let (s0, s1) = (vec![1.0, 0.0], vec![0.0, 1.0]);
        for t in [
            Transition {
                state: s0.clone(),
                action: 0,
                reward: 0.0,
                next: s1.clone(),
                done: false,
            },
            Transition {
                state: s1.clone(),
                action: 0,
                reward: 1.0,
                next: s1.clone(),
                done: true,
            },
        ] {
            agent.remember(t);
        }
        for _ in 0..400 {
            agent.update();
        }
        let (q0, q1) = (agent.q_values(&s0)[0], agent.q_values(&s1)[0]);
        assert!((q1 - 1.0).abs() < 0.1, "{q1}");
        assert!((q0 - 0.5).abs() < 0.1, "{q0}");
    }
}
