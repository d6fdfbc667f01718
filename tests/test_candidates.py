"""The update candidates under study (sb3_grcpo.experiments.candidates): what their arms train."""

import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_grcpo import PCPO
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, stochastic_episode_costs
from sb3_grcpo.experiments.arms import ARMS, Arm
from sb3_grcpo.experiments.candidates import PooledCostPCPO, pooled_mean

TOY_KWARGS = dict(
    n_steps=100,
    batch_size=100,
    gamma=0.95,
    target_kl=0.02,
    cost_limit=4.0,
    policy_kwargs=dict(net_arch=[16], log_std_init=-0.5),
)


def rollout(model):
    _, callback = model._setup_learn(model.n_steps * 10)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    return next(model.rollout_buffer.get(batch_size=None))


def surrogate_gradient(model, observations, actions, log_prob, cost_advantages, actor_params):
    """The gradient of mean(A_C * pi(a|s) / pi_k(a|s)) at the model's policy, written out."""
    distribution = model.policy.get_distribution(observations)
    surrogate = (cost_advantages * th.exp(distribution.log_prob(actions) - log_prob)).mean()
    return th.cat([g.flatten() for g in th.autograd.grad(surrogate, actor_params)])


def test_pooled_mean_weighs_each_rollout_by_the_decay_to_its_age():
    gradients = [th.tensor([1.0]), th.tensor([2.0]), th.tensor([4.0])]
    assert pooled_mean(gradients, 0.5).item() == pytest.approx((1.0 + 0.5 * 2.0 + 0.25 * 4.0) / 1.75)
    assert pooled_mean(gradients[:1], 0.5).item() == 1.0
    assert pooled_mean(gradients, 1.0).item() == pytest.approx(7.0 / 3.0)


@pytest.mark.parametrize("estimate", ["cross_fit", "in_sample"])
def test_the_first_update_is_pcpos_and_later_ones_pool_the_importance_weighted_cost_gradients(estimate):
    env = make_vec_env(ConstrainedBanditEnv, n_envs=2, seed=0)
    model = PooledCostPCPO("MlpPolicy", env, seed=0, projection_estimate=estimate, cost_gradient_rollouts=3, **TOY_KWARGS)
    first = rollout(model)
    pcpo_terms = PCPO.policy_gradients(model, first)
    terms = model.policy_gradients(first)  # nothing pooled yet: PCPO's gradients
    assert th.allclose(terms.a, pcpo_terms.a) and th.allclose(terms.g, pcpo_terms.g)
    assert len(model._past_rollouts) == 1

    # move the policy, so that the first rollout's importance weights differ from 1
    with th.no_grad():
        for param in terms.actor_params:
            param.add_(0.05 * th.randn_like(param))
    second = rollout(model)
    current = PCPO.policy_gradients(model, second)
    pooled = model.policy_gradients(second)
    assert th.allclose(pooled.g, current.g)  # the reward gradient is the current rollout's alone
    past = model._past_rollouts[0]
    if estimate == "in_sample":
        old = surrogate_gradient(
            model, past.observations, past.actions, past.log_prob, past.cost_advantages, terms.actor_params
        )
        assert th.allclose(pooled.a, (current.a + 0.5 * old) / 1.5, atol=1e-6)
    else:  # each half pools the same half of the earlier rollout
        for half, current_half, mask in (
            (pooled.halves.a_a, current.halves.a_a, past.in_a),
            (pooled.halves.a_b, current.halves.a_b, ~past.in_a),
        ):
            old = surrogate_gradient(
                model,
                past.observations[mask],
                past.actions[mask],
                past.log_prob[mask],
                past.cost_advantages[mask],
                terms.actor_params,
            )
            assert th.allclose(half, (current_half + 0.5 * old) / 1.5, atol=1e-6)
        share = pooled.halves.share_a
        assert th.allclose(pooled.a, share * pooled.halves.a_a + (1 - share) * pooled.halves.a_b)
    assert len(model._past_rollouts) == 2
    model.policy_gradients(rollout(model))
    assert len(model._past_rollouts) == 2  # the pool keeps cost_gradient_rollouts - 1 earlier rollouts


def test_the_pooled_candidate_meets_the_limit_that_trpo_ignores_and_refuses_bad_arguments():
    # as PCPO's known answer (tests/test_pcpo.py): TRPO ends at a cost of 18-20 of 20 steps
    th.manual_seed(0)
    env = make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=0)
    model = PooledCostPCPO("MlpPolicy", env, seed=0, **TOY_KWARGS).learn(8000)
    cost, reward = stochastic_episode_costs(model, make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=100))
    assert cost <= 4.0 + 1.5
    assert reward > -12.0  # well above the trivially safe answer (always -1): -20
    with pytest.raises(ValueError, match="cost_gradient_rollouts"):
        PooledCostPCPO("MlpPolicy", env, cost_gradient_rollouts=0, **TOY_KWARGS)
    with pytest.raises(ValueError, match="cost_gradient_decay"):
        PooledCostPCPO("MlpPolicy", env, cost_gradient_decay=0.0, **TOY_KWARGS)


def test_an_arm_trains_its_candidate_and_refuses_one_of_another_algorithm():
    assert ARMS["pcpo_rate_pooled_cost"].model_class is PooledCostPCPO
    assert ARMS["pcpo_rate"].model_class is PCPO
    with pytest.raises(ValueError, match="not a candidate of 'ppo'"):
        Arm("x", "ppo", "ppo", candidate="pooled_cost_gradient")
    with pytest.raises(ValueError, match="not a candidate"):
        Arm("x", "pcpo", "pcpo", candidate="no_such_candidate")
