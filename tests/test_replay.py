import jax
import jax.numpy as jnp
import numpy as np

from robustdrl.replay import Transition, replay_add, replay_init, replay_sample


def batch(start, n):
    idx = np.arange(start, start + n, dtype=np.float32)
    return Transition(
        obs=np.stack([idx, -idx], 1), action=np.arange(start, start + n) % 3, reward=idx,
        next_obs=np.stack([idx + 1, -idx - 1], 1), terminated=(idx % 2 == 0), truncated=(idx % 3 == 0),
    )


def test_wraps_around_and_keeps_the_newest():
    buf = replay_init(5, (2,))
    buf = replay_add(buf, batch(0, 3))
    assert int(buf.size) == 3 and int(buf.position) == 3
    buf = replay_add(buf, batch(3, 4))  # 7 transitions into capacity 5
    assert int(buf.size) == 5 and int(buf.position) == 2
    # slots 0, 1 were overwritten by transitions 5, 6
    np.testing.assert_array_equal(np.asarray(buf.data.reward), [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(np.asarray(buf.data.terminated), [False, True, True, False, True])
    np.testing.assert_array_equal(np.asarray(buf.data.truncated), [False, True, False, True, False])


def test_batch_larger_than_capacity_keeps_last_entries():
    buf = replay_add(replay_init(4, (2,)), batch(0, 10))
    assert sorted(np.asarray(buf.data.reward).tolist()) == [6, 7, 8, 9]
    assert int(buf.size) == 4


def test_samples_only_filled_entries_and_rows_stay_consistent():
    buf = replay_add(replay_init(100, (2,)), batch(0, 7))
    sample = replay_sample(buf, jax.random.PRNGKey(0), 256)
    rewards = np.asarray(sample.reward)
    assert rewards.max() <= 6 and rewards.min() >= 0
    np.testing.assert_array_equal(np.asarray(sample.obs)[:, 0], rewards)
    np.testing.assert_array_equal(np.asarray(sample.next_obs)[:, 0], rewards + 1)
    np.testing.assert_array_equal(np.asarray(sample.terminated), rewards % 2 == 0)


def test_add_is_jittable_with_donation():
    add = jax.jit(replay_add, donate_argnums=0)
    buf = replay_init(8, (2,))
    for k in range(3):
        buf = add(buf, jax.tree.map(jnp.asarray, batch(3 * k, 3)))
    assert int(buf.size) == 8 and int(buf.position) == 1
