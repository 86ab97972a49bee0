# The quick preset (the default), every learner's, and the one home of every training value
# (conf/train/paper.yaml lists the paper preset's differences). At most 5 minutes on 2 cores. The
# paper fixes the networks, the learning rates (1e-4 / 1e-3) and the discount (0.9); the other values are measured choices
# (README, "DDPG training"), SPEC §4 gives the starting point.
defaults:
  - schema
  - _self_

preset: quick
frames: ${algo.quick_frames}  # environment steps in all: the learner's own (conf/algo/: DDPG, SAC 80k, TD3 120k)
n_envs: 8                # training plants stepped together (one episode each per collector batch)
episode_len: 200         # T: an episode is truncated after T steps
batch_size: 256          # SPEC §4: 256 converged where 64 did not
buffer_size: 1000000
updates_per_frame: 1.0
learning_starts: 0       # frames collected before the first update
lr_actor: 1.0e-4         # paper
lr_critic: 1.0e-3        # paper
gamma: 0.9               # paper
tau: 1.0e-3              # target smoothing (MATLAB default)
noise_theta: 0.15        # Ornstein–Uhlenbeck, MATLAB rlDDPGAgent defaults, in action units
noise_sigma: 0.3
noise_decay_frames: 0    # 0: constant noise
noise_end: 1.0
u_max: 100.0             # |u_r| ≤ 100 (paper)
obs_scale: 0.1           # observations scaled by 0.1 (SPEC §4)
last_init: 3.0e-3        # actor's last layer initialised in ±3e-3 (SPEC §4)
T_h: 20.0                # eq:reward threshold (SPEC §4: 20 trained where 50 did not)
psi: 0.1                 # eq:reward
x0_low: -2.0             # training x0 uniform in [x0_low, x0_high]^n (SPEC §4 default)
x0_high: 2.0
mirror: true             # store (x,u,r,x') and (-x,-u,r,-x'): the plant, q and reward are odd/even
eval_every: 2000         # frames between noise-free evaluations (10 episodes); the best policy is kept
checkpoint_every: 16000
resume: false
threads: 1
compile: false           # true: each update's losses and Adam steps under torch.compile (inductor; warm-up 10–20 s, cached on disk)
jobs: 0                  # processes training missing seeds at once (0: one per usable core; one on a GPU);
                         # also the learners report's row evaluations at once
ensemble: false          # true: train missing seeds as one ensemble in this process (fused updates)
alpha2: null             # [lo, hi]: each episode switches A → A_w(α2), α2 ~ U[lo, hi], at t_d ~ U{10,…,30}
p_bar: null              # [lo, hi]: packet loss in training, p̄ ~ U[lo, hi] per episode (null: none)
observe_ack: false       # true: the learner also observes η(k−1) and the applied input η v(k−1)
restart_at: ${algo.quick_restart_at}  # frames after which a hopeless attempt restarts, while as many remain (0: never)
restart_tail: 1.0        # hopeless: 3 evaluations in a row left some selection state's tail max ‖x‖ (nominal plant) above this
attempts: 3              # attempts at most (fresh networks, buffer and seed each), sharing train.frames
eval_target: true        # also evaluate the target actor (Polyak average) and keep it when better
selection_states: 8      # keep-best and the restart rule judge a policy from this many held-out x0 ...
selection_seed: 7919     # ... a Latin hypercube of the training box drawn with this seed (never the test x0)
