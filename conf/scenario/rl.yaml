# @package _global_
# A learner of conf/algo/ (algo=ddpg|td3|sac), trained per `train`, evaluated with η ≡ 1.
scenario:
  name: rl
  controllers: ["${algo.name}"]
