#!/usr/bin/env bash
# The fixes tried for the targets that 06_agent's first runs missed (issue 9). Rerun: bash results/agents/fixes.sh
# Each run resumes where it stopped; finished runs are skipped. One run at a time (1 torch thread each).
# The learned-reward runs here fit the env's 0/1 reward (reward_target=env, the default; said explicitly);
# planning_reward.sh has the runs whose reward model learns the reward the oracle planner is given.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run
# 1. cart-pole, learned reward: the reward model's residual of r in h (thin.reward_in_h), KSRL, 3 seeds
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-r-in-h/ksrl/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.reward_in_h=true
done
# 2. pendulum: a 30-step look-ahead (MPC-PSRL's public code), both algorithms, 3 seeds
for s in 0 1 2; do for a in mpc-psrl ksrl; do
  run results/agents/envs/pendulum-horizon-30/$a/s$s --env pendulum --algo $a --seed $s $LIGHT --set cem.horizon=30
done; done
# 3. reacher: the paper's CEM (400/40/25/5, the default: no cem override), 30 episodes, seed 0
for a in mpc-psrl ksrl; do
  run results/agents/envs-paper-cem/reacher/$a/s0 --env reacher --algo $a --seed 0
done
# 4. cart-pole, learned reward: the network on all data, the BLR on the dictionary (thin.net_data=all), KSRL, 3 seeds
#    (the probe in 06_agent found KSRL's KSD-thinned dynamics dictionary, not the reward model, breaks planning)
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-net-on-all-data/ksrl/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.net_data=all
done
# 5. cart-pole, learned reward: the conditional score (s' block only; thin.score=conditional), KSRL, 3 seeds
#    (06's state-spread check: the conditional score keeps less spread-out states than the joint one)
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-conditional/ksrl/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.score=conditional
done
# 6. cart-pole, learned reward: is it the dictionary's size or its choice? KSRL at larger floors (c = 0.5: 605 of 3,200,
#    c = 1: 1,209) and a random dictionary of KSRL's default size (363), 3 seeds each
for s in 0 1 2; do
  for c in 0.5 1; do
    run results/agents/envs/cartpole-learned-reward-floor/ksrl-c$c/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.floor_c=$c
  done
  run results/agents/envs/cartpole-learned-reward-floor/random-c0.3/s$s --env cartpole --algo random --seed $s --no-oracle-reward --set reward_target=env $LIGHT
done
# 7. cart-pole, learned reward, the conditional score (item 5) with the reward model on all data
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-conditional-reward-on-all-data/ksrl/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.score=conditional --set reward_data=all
done
# 8. cart-pole, learned reward: the conditional score (item 5) at the floor c = 1 (1,209 of 3,200): size or choice?
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-floor/ksrl-conditional-c1/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.score=conditional --set thin.floor_c=1
done
# 9. cart-pole, learned reward: the conditional score with the reward's residual in h (the paper thins for P and R together)
for s in 0 1 2; do
  run results/agents/envs/cartpole-learned-reward-conditional-r-in-h/ksrl/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.score=conditional --set thin.reward_in_h=true
done
# 10. cart-pole, learned reward, 30 episodes instead of 15 (does the learned reward need longer runs?): MPC-PSRL and KSRL
#     with the conditional score, seed 0 (the two ran side by side, one core each)
for a in mpc-psrl ksrl; do
  extra=""; [ $a = ksrl ] && extra="--set thin.score=conditional"
  run results/agents/envs/cartpole-learned-reward-30-episodes/$a/s0 --env cartpole --algo $a --seed 0 --episodes 30 --no-oracle-reward --set reward_target=env $LIGHT $extra
done
