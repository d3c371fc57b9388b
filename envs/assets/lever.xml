<!-- Lever sliding: a floating 3-DoF gripper slides a lever handle along its track to the end stop.
     Geom groups: 0 scene, 1 gripper, 2 lever base/light, 3 grasp targets (the beam sensor sees only 3).
     Every contact comes from the explicit <pair>s below (contype/conaffinity 0 keeps MJX's slot count small). -->
<mujoco model="lever">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" iterations="4" ls_iterations="6" cone="pyramidal" integrator="implicitfast">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001"/>
  </default>

  <asset>
    <!-- mjx.ray indexes mat_rgba, so the model needs at least one material -->
    <material name="matte" rgba="1 1 1 1"/>
  </asset>

  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.2" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.5 0.5 0.01" rgba="0.75 0.75 0.72 1" group="0"/>
    <!-- the static depth camera looks straight down on the placement region: x, y are image
         coordinates and the height is the depth, so no axis of the target error hides in another
         (a view from the gripper's side at 45 degrees mixed y with z; BENCHMARKS.md, "The lever's depth camera") -->
    <camera name="depth_cam" pos="0 0.12 0.55" xyaxes="1 0 0 0 1 0" fovy="45"/>

    <!-- TCP (the point between the pads) sits at qpos[0:3] of the three slide joints -->
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gx" type="slide" axis="1 0 0" damping="1"/>
      <joint name="gy" type="slide" axis="0 1 0" damping="1"/>
      <joint name="gz" type="slide" axis="0 0 1" damping="1"/>
      <geom name="palm" type="box" size="0.04 0.015 0.008" pos="0 0 0.035" mass="0.5" rgba="0.25 0.25 0.28 1" group="1"/>
      <site name="tcp" pos="0 0 0" size="0.004"/>
      <!-- the fingers close along x, the lever's slide direction, so pulling pushes on a pad face -->
      <!-- 40 mm wide pads (y): with 20 mm ones a 5-10 mm error across the track already lost the
           handle, and the GMM's success at 1 cm target noise was 30% (BENCHMARKS.md "Which target error
           each task tolerates") -->
      <body name="finger_l" pos="-0.03 0 0" gravcomp="1">
        <joint name="finger_l" type="slide" axis="1 0 0" range="0 0.025" damping="5" armature="0.01"/>
        <geom name="pad_l" type="box" size="0.005 0.02 0.025" mass="0.05" rgba="0.2 0.7 0.3 1" group="1"/>
      </body>
      <body name="finger_r" pos="0.03 0 0" gravcomp="1">
        <joint name="finger_r" type="slide" axis="-1 0 0" range="0 0.025" damping="5" armature="0.01"/>
        <geom name="pad_r" type="box" size="0.005 0.02 0.025" mass="0.05" rgba="0.2 0.7 0.3 1" group="1"/>
      </body>
    </body>

    <!-- the base's body_pos is set per episode (the env swaps it into the mjx.Model it steps) -->
    <body name="lever_base" pos="0 0.15 0">
      <geom name="base" type="box" size="0.07 0.025 0.01" pos="0 0 0.01" rgba="0.3 0.35 0.55 1" group="2"/>
      <geom name="light" type="box" size="0.012 0.012 0.008" pos="0.085 0 0.008" rgba="0.25 0.2 0.1 1" group="2"/>
      <!-- the handle's post stands 50 mm above the base top -->
      <body name="lever" pos="-0.03 0 0.02">
        <joint name="lever" type="slide" axis="1 0 0" range="0 0.06" frictionloss="3" damping="5" armature="0.05"/>
        <geom name="handle" type="capsule" fromto="0 0 0.008 0 0 0.042" size="0.008" mass="0.1" rgba="0.85 0.2 0.15 1" group="3"/>
        <site name="handle" pos="0 0 0.035" size="0.004"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="pad_l" geom2="handle" solref="0.01 1"/>
    <pair geom1="pad_r" geom2="handle" solref="0.01 1"/>
  </contact>

  <actuator>
    <!-- ctrl = commanded Cartesian velocity; forcerange makes pushing into things jam, not teleport -->
    <velocity name="vx" joint="gx" kv="300" forcerange="-25 25"/>
    <velocity name="vy" joint="gy" kv="300" forcerange="-25 25"/>
    <velocity name="vz" joint="gz" kv="300" forcerange="-25 25"/>
    <position name="finger_l" joint="finger_l" kp="500" ctrlrange="0 0.025"/>
    <position name="finger_r" joint="finger_r" kp="500" ctrlrange="0 0.025"/>
  </actuator>
</mujoco>
