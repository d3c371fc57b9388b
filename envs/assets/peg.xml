<!-- Peg insertion: a floating 3-DoF gripper holds a 50 mm box peg by pad friction above a board
     with a 56 mm square hole (3 mm clearance per side) whose rim edges are rounded (3 mm beads).
     Lengths in m. Geometry that PegConfig controls (clearance, rim radius, the board top's slope
     toward the hole) is rewritten by envs/peg.py through MjSpec; the numbers here are those of a
     flat board with the default hole and rim.
     All geoms have contype = conaffinity = 0: only the explicit <pair>s below collide, which keeps
     MJX's per-step contact slots to 24 (box-box 4 each, capsule-box 2 each), 48 constraint rows. -->
<mujoco model="peg">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0041667" iterations="4" ls_iterations="6" cone="pyramidal" integrator="implicitfast">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
    <!-- Grasp compliance: 4000 N/m, 0.5 N m/rad about the horizontal axes (the gel lets a held peg
         pivot) and 8 N m/rad about the vertical, overdamped, so jams do not rattle. -->
    <default class="mount_t">
      <joint stiffness="4000" damping="120"/>
    </default>
    <default class="mount_r">
      <joint stiffness="8" damping="0.3"/>
    </default>
    <default class="mount_pivot">
      <joint stiffness="0.5" damping="0.3"/>
    </default>
    <default class="board">
      <geom type="box" group="2" material="board"/>
    </default>
  </default>

  <asset>
    <!-- mjx.ray needs at least one material in the model. -->
    <material name="board" rgba="0.35 0.45 0.75 1"/>
    <material name="peg" rgba="0.85 0.55 0.2 1"/>
    <material name="pad" rgba="0.2 0.7 0.3 1"/>
    <material name="palm" rgba="0.3 0.3 0.3 1"/>
  </asset>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 0.8" xyaxes="1 0 0 0 1 0" fovy="45"/>

    <!-- Board top (bead crest) at the body origin; its xy is moved per episode via mocap_pos.
         Hole half width h = 0.028, rim radius r = 0.003, outer half width 0.1, thickness 0.04. -->
    <body name="board" mocap="true" pos="0 0 0.1">
      <geom name="wall_px" class="board" pos="0.064 0 -0.0215" size="0.036 0.1 0.0185"/>
      <geom name="wall_nx" class="board" pos="-0.064 0 -0.0215" size="0.036 0.1 0.0185"/>
      <geom name="wall_py" class="board" pos="0 0.064 -0.0215" size="0.028 0.036 0.0185"/>
      <geom name="wall_ny" class="board" pos="0 -0.064 -0.0215" size="0.028 0.036 0.0185"/>
      <geom name="rim_px" class="board" type="capsule" fromto="0.031 -0.028 -0.003 0.031 0.028 -0.003" size="0.003"/>
      <geom name="rim_nx" class="board" type="capsule" fromto="-0.031 -0.028 -0.003 -0.031 0.028 -0.003" size="0.003"/>
      <geom name="rim_py" class="board" type="capsule" fromto="-0.028 0.031 -0.003 0.028 0.031 -0.003" size="0.003"/>
      <geom name="rim_ny" class="board" type="capsule" fromto="-0.028 -0.031 -0.003 0.028 -0.031 -0.003" size="0.003"/>
    </body>

    <!-- Gripper origin = the grasp point (pad centres). Velocity actuators with force limits
         command the Cartesian velocity; gravity compensation makes ctrl = 0 hover. -->
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gx" type="slide" axis="1 0 0"/>
      <joint name="gy" type="slide" axis="0 1 0"/>
      <joint name="gz" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0.03" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="palm" type="box" pos="0 0 0.045" size="0.03 0.045 0.01" group="1" material="palm" mass="0"/>
      <geom name="finger_p" type="box" pos="0 0.034 0.025" size="0.03 0.004 0.025" group="1" material="palm" mass="0"/>
      <geom name="finger_n" type="box" pos="0 -0.034 0.025" size="0.03 0.004 0.025" group="1" material="palm" mass="0"/>
      <!-- Gel pads, 60 mm wide (wider than the peg, so its side edges show in the image), 40 mm
           tall, 5 mm thick; their inner faces touch the peg faces (y = +-25 mm). -->
      <geom name="pad_p" type="box" pos="0 0.0275 0" size="0.03 0.0025 0.02" group="1" material="pad" mass="0"/>
      <geom name="pad_n" type="box" pos="0 -0.0275 0" size="0.03 0.0025 0.02" group="1" material="pad" mass="0"/>
      <!-- The held peg: 50 mm square, 80 mm long, top 5 mm above the pad centres. It hangs on a
           6-DoF spring-damper mount at the grasp point that stands for the gel's compliance
           (see envs/peg.py); gravcomp because the grasp reference is taken holding the peg. -->
      <body name="peg" pos="0 0 0" gravcomp="1">
        <joint name="mx" type="slide" axis="1 0 0" class="mount_t"/>
        <joint name="my" type="slide" axis="0 1 0" class="mount_t"/>
        <joint name="mz" type="slide" axis="0 0 1" class="mount_t"/>
        <joint name="rx" type="hinge" axis="1 0 0" class="mount_pivot"/>
        <joint name="ry" type="hinge" axis="0 1 0" class="mount_pivot"/>
        <joint name="rz" type="hinge" axis="0 0 1" class="mount_r"/>
        <geom name="peg" type="box" pos="0 0 -0.035" size="0.025 0.025 0.04" group="3" material="peg" mass="0.1"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- The hole walls and board top are smooth (condim 1): a frictionless pyramidal contact is
         one constraint row instead of four, so the 16 wall slots cost 16 rows, not 64 (nefc 48).
         The rim beads, where the peg jams and the pads feel it, keep their friction. -->
    <pair geom1="peg" geom2="wall_px" condim="1" solref="0.005 1"/>
    <pair geom1="peg" geom2="wall_nx" condim="1" solref="0.005 1"/>
    <pair geom1="peg" geom2="wall_py" condim="1" solref="0.005 1"/>
    <pair geom1="peg" geom2="wall_ny" condim="1" solref="0.005 1"/>
    <pair geom1="peg" geom2="rim_px" condim="3" friction="0.3 0.3" solref="0.005 1"/>
    <pair geom1="peg" geom2="rim_nx" condim="3" friction="0.3 0.3" solref="0.005 1"/>
    <pair geom1="peg" geom2="rim_py" condim="3" friction="0.3 0.3" solref="0.005 1"/>
    <pair geom1="peg" geom2="rim_ny" condim="3" friction="0.3 0.3" solref="0.005 1"/>
  </contact>

  <actuator>
    <velocity name="vx" joint="gx" kv="300" forcerange="-30 30"/>
    <velocity name="vy" joint="gy" kv="300" forcerange="-30 30"/>
    <velocity name="vz" joint="gz" kv="300" forcerange="-15 15"/>
  </actuator>
</mujoco>
