"""Ring replay buffer: wrap-around, sampling support, uint8 images, independence under vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sacgmm_jax.rl import replay


def _scalar_spec():
    return {"x": jax.ShapeDtypeStruct((), jnp.float32)}


def _items(values):
    return {"x": jnp.asarray(values, jnp.float32)}


def test_wrap_around_overwrites_oldest():
    buf = replay.init(5, _scalar_spec())
    buf = replay.add(buf, _items([0, 1, 2]))
    assert int(buf.position) == 3 and int(buf.size) == 3
    buf = replay.add(buf, _items([3, 4, 5, 6]))
    np.testing.assert_array_equal(buf.data["x"], [5, 6, 2, 3, 4])
    assert int(buf.position) == 2 and int(buf.size) == 5


def test_add_under_jit_matches_eager():
    buf = replay.init(4, _scalar_spec())
    eager = replay.add(replay.add(buf, _items([1, 2, 3])), _items([4, 5]))
    add = jax.jit(replay.add)
    jitted = add(add(buf, _items([1, 2, 3])), _items([4, 5]))
    np.testing.assert_array_equal(eager.data["x"], jitted.data["x"])
    np.testing.assert_array_equal(jitted.data["x"], [5, 2, 3, 4])


def test_sample_only_filled_slots():
    buf = replay.init(100, _scalar_spec())
    buf = replay.add(buf, _items(np.arange(1, 8)))
    x = np.asarray(replay.sample(buf, jax.random.key(0), 2000)["x"])
    assert set(np.unique(x)) == set(range(1, 8))  # never an empty slot (0), every filled one seen


def test_uint8_image_round_trip():
    spec = replay.transition_spec({"state": jax.ShapeDtypeStruct((3,), jnp.float32),
                                   "image": jax.ShapeDtypeStruct((2, 8, 8), jnp.float32)}, 2)
    buf = replay.init(4, spec)
    assert buf.data.obs["image"].dtype == jnp.uint8 and buf.data.next_obs["image"].dtype == jnp.uint8
    key = jax.random.key(1)
    img = jax.random.uniform(key, (4, 2, 8, 8))
    items = replay.Transition(
        obs={"state": jnp.ones((4, 3)), "image": img},
        action=jnp.zeros((4, 2)),
        reward=jnp.arange(4.0),
        next_obs={"state": jnp.ones((4, 3)), "image": img},
        terminated=jnp.zeros(4, bool),
        truncated=jnp.zeros(4, bool),
    )
    buf = replay.add(buf, items)
    batch = replay.sample(buf, jax.random.key(2), 16)
    back = batch.obs["image"]
    assert back.dtype == jnp.float32
    idx = np.asarray(batch.reward).astype(int)  # rewards identify the slot
    err = np.abs(np.asarray(back) - np.asarray(img)[idx])
    assert err.max() <= 0.5 / 255 + 1e-6
    # uint8 levels come back as k / 255 to float32 rounding (GPUs may divide by multiplying by
    # 1 / 255: one ulp).
    levels = jnp.full((1, 2, 8, 8), 37 / 255)
    one = jax.tree.map(lambda x: x[:1], items).replace(obs={"state": jnp.ones((1, 3)), "image": levels})
    buf1 = replay.add(replay.init(1, spec), one)
    np.testing.assert_array_max_ulp(np.asarray(replay.sample(buf1, key, 1).obs["image"]), np.asarray(levels), maxulp=1)


def test_vmapped_buffers_stay_independent():
    bufs = jax.vmap(lambda _: replay.init(6, _scalar_spec()))(jnp.arange(2))
    items = {"x": jnp.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]])}
    bufs = jax.vmap(replay.add)(bufs, items)
    np.testing.assert_array_equal(bufs.data["x"], [[1, 2, 3, 0, 0, 0], [10, 20, 30, 0, 0, 0]])
    keys = jax.random.split(jax.random.key(3), 2)
    batched = jax.vmap(lambda b, k: replay.sample(b, k, 50))(bufs, keys)["x"]
    for i in range(2):
        single = replay.add(replay.init(6, _scalar_spec()), {"x": items["x"][i]})
        np.testing.assert_array_equal(batched[i], replay.sample(single, keys[i], 50)["x"])
    assert set(np.unique(batched[0])) <= {1, 2, 3} and set(np.unique(batched[1])) <= {10, 20, 30}


def test_memory_bytes_matches_allocation():
    spec = replay.transition_spec({"state": jax.ShapeDtypeStruct((3,), jnp.float32),
                                   "image": jax.ShapeDtypeStruct((2, 64, 64), jnp.float32)}, 21)
    cap = 10
    buf = replay.init(cap, spec)
    actual = sum(x.nbytes for x in jax.tree.leaves(buf.data)) + buf.position.nbytes + buf.size.nbytes
    assert replay.memory_bytes(cap, spec) == actual
    # uint8 images: two images of 2*64*64 bytes dominate; float32 would be 4x that.
    per_item = 2 * 2 * 64 * 64 + 4 * (3 + 3 + 21 + 1) + 2
    assert replay.memory_bytes(1000, spec) == 1000 * per_item + 8


def test_bad_input_raises():
    with pytest.raises(ValueError, match="capacity"):
        replay.init(0, _scalar_spec())
    buf = replay.init(3, _scalar_spec())
    with pytest.raises(ValueError, match="cannot add 4"):
        replay.add(buf, _items([1, 2, 3, 4]))
    with pytest.raises(ValueError, match="shape"):
        replay.add(buf, {"x": jnp.zeros((2, 5))})
    with pytest.raises(ValueError, match="structure"):
        replay.add(buf, {"y": jnp.zeros((2,))})
    with pytest.raises(ValueError, match="state"):
        replay.transition_spec({"image": jax.ShapeDtypeStruct((1, 8, 8), jnp.float32)}, 1)
