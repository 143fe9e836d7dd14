"""The Gymnasium adapter passes Gymnasium's own checker and is seeded."""

import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from gpp.gym_env import GppEnv, register_envs  # noqa: E402


@pytest.mark.parametrize(
    ("problem", "params"),
    [("vrp", {}), ("vrp", {"view": "mdp"}), ("maze", {}), ("vrp", {"p_fail": 0.1})],
)
def test_env_checker(problem, params):
    check_env(GppEnv(problem, **params), skip_render_check=True)


def test_seeded_episode_and_smdp_duration():
    def episode(seed):
        env = GppEnv("vrp", gamma=0.99, p_fail=0.1)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(50):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert info["duration"] > 0  # dt units; continuous options may end mid-step
            out += [obs, r]
            if term or trunc:
                break
        return out

    assert episode(3) == episode(3)
    assert episode(3) != episode(4)


def test_registered_ids_make_envs():
    register_envs()
    env = gymnasium.make("gpp/maze-v0")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
