# Default run = the paper's synthetic cell (16 x 16, k = 5, J = 4, sigma2 = 0.005).
defaults:
  - policy: nats
  - noise: bands       # bands (model §2) | fitted (model §7, from detector samples)
  - _self_
  - sensing: pyramid   # pyramid (model §2) | region (model §11: s x s squares) | a module
  - team: same         # same (every agent senses alike) | ground_aerial (model §13)
  - experiment: null   # experiment=NAME (conf/experiment/) runs a paper sweep
  - override hydra/launcher: nats_local   # multiruns: batch cells that share a program
  - override hydra/sweeper: nats_basic    # Hydra's basic sweeper, composing once per structure

k: 5                    # number of targets (0 <= k <= M)
J: 4                    # agents
T: 128                  # measurements per trial, all agents together (T >= J)
trials: 40              # seeded trials; trial i uses fold_in(PRNGKey(seed), i)
seed: 0
mu_s: 1.0               # target signal
precision: float32      # float32 | float64
estimate: policy        # the support the recovery metrics score: policy = model §8 (the SBL
                        # estimate mu > max(mu)/2; BinTS's MAP, RSI's declared set), the paper's
                        # metric | llr = every cell's likelihood-ratio test of the pooled data
                        # under the world's noise model, clip masses exact (nats_jax/llr.py)

grid:
  n1: 16                # columns (index l)
  n2: 16                # rows (index h)
  cell_size: 1.0        # metres per cell (travel)
  start_cell: 0         # cell every agent stands on at time 0

terrain:                # occlusion by a height map (model §2); none = open ground
  kind: none            # none | generated | file
  path: null            # file: .npy (metres) or GeoTIFF (extra nats_jax[geotiff])
  seed: 0               # generated: seeded spectral terrain
  relief_m: 21.0        # generated: max - min height (the paper's field: 21 m)
  fine_size: 5.0        # metres per fine pixel; grid.cell_size / fine_size an integer
  observer_height: 2.0  # metres above the ground at the agent's cell
  visible_fraction: 0.5  # a slot is valid if at least this much of its cell is in sight

sim:
  mode: async           # async | sync
  jitter: 0.5           # task duration 1 + U(-jitter, jitter), jitter in [0, 1)
  latency: 0.0          # others see a measurement this long after it completes
  p_drop: 0.0           # probability a measurement never reaches another agent
  sense_time: 1.0       # base task duration
  speed: null           # metres per time unit; null = travel takes no time (durations
                        # are sense_time * (1 + U(-jitter, jitter)) + distance / speed)
  fail_rate: 0.0        # agents fail for good at Exponential(fail_rate) times (0: never)
  fail_times: []        # or at configured times, agents 0, 1, ... (null: never)
  J_max: null           # async: pad the agent axis to J_max slots, so a sweep over J <= J_max
                        # compiles once (results identical to the unpadded run)
  memory_mb: 4096       # device memory bound: bigger cells run in chunks of trials
  max_decisions: 1.0e+08  # refuse a cell of more decisions (trials x T, each weighed by its work: grid,
                          # sbl.em_iters, cast.simulations, world.max_steps) than this before any work, with
                          # an estimate of its time; raise it to run such a cell
  check_actions: true   # refuse a run whose policy returned an action outside its table or
                        # with no valid slot, or decided from a non-finite belief (a flag per trial)
  budget: null          # mission time (model §13): a task ending after it never completes, and
                        # the metrics repeat their last value; null = no limit (T measurements)

world:
  targets: uniform      # uniform (model §2) | stealthy (model §13: the 40% most concealed cells,
                        # by 1 / mean visibility; needs a terrain)
  motion: static        # static (targets never move) | walk (model §16: Poisson steps between events)
  move_rate: 0.0        # walk: steps per time unit of each target (Poisson); 0 = no motion
  max_steps: 3          # walk: at most this many steps per target between two events (at most 100:
                        # a target that walks further between two events is spread over any grid)

metrics:                # metrics for moving targets (model §16)
  ospa_cutoff: 3.0      # OSPA's cutoff c in cells (order 1; world.motion=walk)

sbl:
  a: 0.1                # InvGamma(a, b) hyperprior on the prior variances
  b: 1.0
  gamma0: 1.0e+08       # EM starts from gamma = gamma0
  em_iters: 30          # EM iterations (at most 1000)
  binarize: true        # post-process Thompson samples to {0, mu_s}
  forget: null          # tau (model §16): each reading's 1/s and y/s weigh exp(-age / tau) (policies on
                        # cell statistics); null = off (every reading counts for good)

reward:
  alpha: 0.0            # travel weight; 0 = no travel term
  radius: null          # NATS candidates: actions within this many metres of the agent
                        # (the paper's local action set); null = every action (model §4)
  risk: 0.0             # STAR's visibility-risk weight w_v (model §13); 0 = no risk term
  normalize: mean       # each term of the score over the candidates: mean = x / mean (model §4,
                        # the NATS paper) | ptp = (x - min) / (max - min) (model §13, the GUTS/STAR code)
  threat_prior: 0.05    # STAR's threat level of a cell never read, and the cap where the posterior
                        # mean is 0 (model §13; the STAR code's threat_prior_inside_sp)
  cost: 0.0             # CAST's cost weight lambda: a search step's reward is the error it removes
                        # minus lambda x its task duration (model §15; policy=cast)

cast:                   # cost-aware lookahead (model §15; policy=cast)
  simulations: 32       # policy=cast: tree-search simulations per decision (model §15; at most 10000:
                        # a decision of 10000 takes about 8000 NATS decisions' time)
  depth: 3              # policy=cast: imagined actions per search path (at most 1000)
  branches: 16          # policy=cast: a search node's branches: the Pareto front of (expected error,
                        # task duration) over its valid actions, then the best by error and by the
                        # cost-weighted score (model §15; at most 1024)
  branching: pareto     # policy=cast: which actions a node branches over: pareto (the Pareto front of
                        # (error, duration), then the best by error and by score) or prior (the best by
                        # the prior alone; the ablation of model §15)
  prior_cost: true      # policy=cast: the prior carries lambda x duration/mean(duration) (false: the
                        # ablation, the prior is -L/mean(L) - NATS's alpha term alone)

report_T: null          # recovery printed at these T (in [1, T]); null: T/4, 3T/8, T/2, 3T/4, T
thresholds: [0.5, 0.7]  # time to mean full recovery > threshold
progress: true          # progress bar on runs longer than ~2 s
render: false           # also write episode.gif (or .mp4) and episode.png of trial 0
figure: null            # the cell's recovery.png: null = in single runs only (a multirun's
                        # cells get theirs from aggregate --cell-figures); true | false
resume: true            # skip when the run folder holds a complete result of the
                        # same config and code version; false reruns (--force)

aggregate:              # figure drawn when a multirun is aggregated
  kind: curves          # curves | agents | sparsity | travel | budget | noise | cost
  threshold: 0.7
  title: ""
  paired: null          # [a, b]: also trial-by-trial differences a - b (paired.csv)

objective:              # the value a run returns (mean over trials)
  metric: null          # what a run returns to a sweeper that optimises (hydra/sweeper=optuna):
                        # null = nothing | found_by_budget = targets located within `at` metres of
                        # travel per agent | full_recovery = mean full recovery at T = `at`
  at: null              # the travel budget in metres, or the T

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
