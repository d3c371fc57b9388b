"""How fast is MJX on this CPU with the installed jax? Settles the CPU version pin.

Times (a) one un-scanned `jit(mjx.step)` call on a single env and (b) a 32-step `lax.scan` of
`mjx.step`, single env and 64 vmapped envs, on a small peg-in-socket scene (box peg on a
3-axis floating gripper, a socket of 4 boxes, explicit contact pairs).

    python bench/jax_cpu_step.py --out bench/results/jax_cpu_step_$(python -c 'import jax;print(jax.__version__)').json
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

SCENE = """
<mujoco>
  <option timestep="0.004" integrator="implicitfast" iterations="4" ls_iterations="6" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <asset><material name="m"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size=".5 .5 .1" contype="0" conaffinity="0"/>
    <geom name="w0" type="box" pos=".043 0 .02" size=".015 .058 .02" contype="0" conaffinity="0"/>
    <geom name="w1" type="box" pos="-.043 0 .02" size=".015 .058 .02" contype="0" conaffinity="0"/>
    <geom name="w2" type="box" pos="0 .043 .02" size=".028 .015 .02" contype="0" conaffinity="0"/>
    <geom name="w3" type="box" pos="0 -.043 .02" size=".028 .015 .02" contype="0" conaffinity="0"/>
    <body name="hand" pos="0.01 0 .15" gravcomp="1">
      <joint name="x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1"/>
      <joint name="z" type="slide" axis="0 0 1" damping="1"/>
      <geom name="peg" type="box" size=".025 .025 .04" pos="0 0 -.04" mass=".1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="peg" geom2="floor"/>
    <pair geom1="peg" geom2="w0"/><pair geom1="peg" geom2="w1"/>
    <pair geom1="peg" geom2="w2"/><pair geom1="peg" geom2="w3"/>
  </contact>
  <actuator>
    <velocity joint="x" kv="300" forcerange="-30 30"/>
    <velocity joint="y" kv="300" forcerange="-30 30"/>
    <velocity joint="z" kv="300" forcerange="-30 30"/>
  </actuator>
</mujoco>
"""


def _time(fn, *args, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--out", default=None)
    args = p.parse_args()

    m = mujoco.MjModel.from_xml_string(SCENE)
    mx = mjx.put_model(m)
    # Peg pushed onto the socket floor, 1 cm off-centre: contacts and solver iterations are live.
    d0 = mjx.make_data(mx).replace(qpos=jnp.array([0.0, 0.0, -0.072]), ctrl=jnp.array([0.0, 0.0, -0.05]))
    res = {"jax": jax.__version__, "mujoco": mujoco.__version__, "python": platform.python_version(),
           "device": str(jax.devices()[0]), "machine": platform.processor() or platform.machine()}

    step = jax.jit(mjx.step)
    t0 = time.perf_counter()
    jax.block_until_ready(step(mx, d0))
    res["single_step_compile_s"] = time.perf_counter() - t0
    res["single_step_ms"] = 1e3 * statistics.median(_time(step, mx, d0, repeats=args.repeats))

    def scan32(model, d):
        return jax.lax.scan(lambda c, _: (mjx.step(model, c), None), d, None, length=32)[0]

    for batch in (1, 64):
        fn = jax.jit(scan32) if batch == 1 else jax.jit(jax.vmap(scan32, in_axes=(None, 0)))
        d = d0 if batch == 1 else jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d0)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(mx, d))
        res[f"scan32_b{batch}_compile_s"] = time.perf_counter() - t0
        sec = statistics.median(_time(fn, mx, d, repeats=args.repeats))
        res[f"scan32_b{batch}_steps_per_s"] = batch * 32 / sec

    for k, v in res.items():
        print(f"{k:28s} {v:.4g}" if isinstance(v, float) else f"{k:28s} {v}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
