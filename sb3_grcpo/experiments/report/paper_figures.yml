# The paper's numbers (section V) that `sb3-grcpo report` sets beside the measurements.
# Read by sb3_grcpo.experiments.report.claims.load_paper_figures; robots and variants as in the env ids.

# Table I (zero-shot, direct transfer): episode cost and reward means.
table_i:
  Ant:
    LongLeg: {cost: 133.14, reward: -193.65}
    ShortLeg: {cost: 78.70, reward: -192.20}
  HalfCheetah:
    LongLeg: {cost: 63.09, reward: 990.59}
    ShortLeg: {cost: 72.42, reward: 990.90}
  Hopper:
    LongLeg: {cost: 80.52, reward: 999.56}
    ShortLeg: {cost: 155.90, reward: 999.56}
  Walker2d:
    LongLeg: {cost: 152.89, reward: 995.63}
    ShortLeg: {cost: 80.44, reward: 996.15}

# Section V.B: GRPCPO's constraint cost after transfer.
grpcpo_cost:
  Ant: {ShortLeg: 0.722, LongLeg: 0.939}
  HalfCheetah: {ShortLeg: 0.524, LongLeg: 0.701}
  Hopper: {ShortLeg: 0.528, LongLeg: 0.701}
  Walker2d: {ShortLeg: 0.876, LongLeg: 0.825}

# Section V.B: GRPCPO's reward improvement over direct transfer, in percent (Walker2d: not reported).
reward_improvement_pct:
  Ant: {ShortLeg: 2202.71, LongLeg: 2263.96}
  HalfCheetah: {ShortLeg: 252.60, LongLeg: 250.26}
  Hopper: {ShortLeg: 122.18, LongLeg: 199.20}

# Section V.C.1: GRPCPO's reward against each method from scratch: the claim in words and as numbers
# (above_pct: the range of GRPCPO's reward above the method, in percent; within_pct: "comparable", the
# largest difference in percent, null where the paper gives none).
baseline_claims:
  Ant:
    ShortLeg: &ant_baselines
      ppo: {text: "59.2%-62.4% above PPO from scratch", above_pct: [59.2, 62.4]}
      pcpo: {text: "27.2%-113.7% above PCPO from scratch", above_pct: [27.2, 113.7]}
    LongLeg: *ant_baselines
  HalfCheetah:
    ShortLeg: &cheetah_baselines
      ppo: {text: "65.5%-68.5% above PPO from scratch", above_pct: [65.5, 68.5]}
      pcpo: {text: "36.0%-46.5% above PCPO from scratch", above_pct: [36.0, 46.5]}
    LongLeg: *cheetah_baselines
  Hopper:
    ShortLeg: &hopper_baselines
      ppo: {text: "comparable to PPO from scratch (< 3% difference)", within_pct: 3}
      pcpo: {text: "27.2%-117.5% above PCPO from scratch", above_pct: [27.2, 117.5]}
    LongLeg: *hopper_baselines
  Walker2d:
    ShortLeg:
      ppo: {text: "15.2% above PPO from scratch", above_pct: [15.2, 15.2]}
      pcpo: {text: "comparable to PCPO from scratch", within_pct: null}
    LongLeg:
      ppo: {text: "13.7% above PPO from scratch", above_pct: [13.7, 13.7]}
      pcpo: {text: "comparable to PCPO from scratch", within_pct: null}

# Section V.C.2: the share of episodes with a violation, in percent: PPO from scratch (a range), GRPCPO (below).
ppo_violation_rate_pct: [12.3, 28.7]
grpcpo_violation_rate_below_pct: 1

# Section V.D (Ant-LongLeg): reward change of each ablation against the full method, in percent.
ablation_reward_change_pct:
  grpcpo_no_risk_net: -49.86
  grpcpo_fixed_threshold: -49.71
  grpcpo_random_init: -49.99

# Where the paper's figures contradict themselves or leave the cost undefined (the report's caveats).
errata:
  - >-
    The paper's figures are not ground truth: Table I reports identical rewards (999.56) for Hopper's two variants,
    Walker2d's rewards are "unavailable", and the ablation's "increase from 0.712 to 0.510" is a decrease.
  - >-
    The paper's GRPCPO costs (0.5-0.9 per episode, over 99% below direct transfer) would, with this per-step 0/1 tilt
    cost summed over the episode, need policies that almost never tilt; the paper does not define what its "cost"
    counts. Here it is the number of tilted steps.
