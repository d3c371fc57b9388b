<!-- Door opening: a floating 3-DoF gripper with an eye-in-hand camera pushes a spring-loaded hinged door open
     by its handle: the door swings away from the robot, so the opening arc continues the approach.
     Geom groups: 0 scene, 1 gripper, 2 door and frame, 3 grasp targets (the beam sensor sees
     only 3). Every contact comes from the explicit <pair>s below. No cylinders: mjx.ray cannot see them. -->
<mujoco model="door">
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
    <light pos="0 -0.3 1.2" dir="0 0.2 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.6 0.6 0.01" rgba="0.75 0.75 0.72 1" group="0"/>

    <!-- TCP (the point between the pads) sits at qpos[0:3] of the three slide joints -->
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gx" type="slide" axis="1 0 0" damping="1"/>
      <joint name="gy" type="slide" axis="0 1 0" damping="1"/>
      <joint name="gz" type="slide" axis="0 0 1" damping="1"/>
      <!-- heavy, so the stiff velocity servos (kv 3000, stiff against the door spring's lag) stay stable
           once their force saturates: kv dt / m stays about 2 -->
      <geom name="palm" type="box" size="0.04 0.015 0.008" pos="0 0 0.035" mass="5.5" rgba="0.25 0.25 0.28 1" group="1"/>
      <site name="tcp" pos="0 0 0" size="0.004"/>
      <!-- eye in hand: beside and behind the palm, looking down between the pads from the open (+x) side -->
      <camera name="wrist_cam" pos="0.06 -0.09 0.08" xyaxes="0.878 0.479 0 -0.257 0.471 0.841" fovy="75"/>
      <!-- the fingers close along x, across the approach: the vertical post enters the open mouth
           horizontally (a straight path from the start, no descent) and then close on it.
           Tolerances (what makes the 1 cm target noise matter): the open mouth is 2 cm wide for a
           1 cm post, so the post enters it only within 5 mm in x (further out it meets a pad's
           front); the beam (pad centre to pad centre) runs 4 mm in front of the seated post's axis,
           so it crosses the short post only within 4 mm in z. A miss pokes the handle without the
           grasp, which DoorEnv does not count as opening the door. -->
      <!-- the back of the mouth: the post comes to rest against it with its axis on the TCP, and it pushes -->
      <geom name="stop" type="box" size="0.01 0.004 0.012" pos="0 -0.009 0" mass="0.02" rgba="0.25 0.25 0.28 1" group="1"/>
      <body name="finger_l" pos="-0.015 -0.004 0" gravcomp="1">
        <joint name="finger_l" type="slide" axis="1 0 0" range="0 0.01" damping="5" armature="0.01"/>
        <geom name="pad_l" type="box" size="0.005 0.012 0.012" mass="0.05" rgba="0.2 0.7 0.3 1" group="1"/>
      </body>
      <body name="finger_r" pos="0.015 -0.004 0" gravcomp="1">
        <joint name="finger_r" type="slide" axis="-1 0 0" range="0 0.01" damping="5" armature="0.01"/>
        <geom name="pad_r" type="box" size="0.005 0.012 0.012" mass="0.05" rgba="0.2 0.7 0.3 1" group="1"/>
      </body>
    </body>

    <!-- the base's body_pos is set per episode (the env swaps it into the mjx.Model it steps) -->
    <body name="door_base" pos="0 0.2 0">
      <geom name="frame" type="box" size="0.012 0.02 0.15" pos="-0.114 0 0.15" rgba="0.45 0.45 0.5 1" group="2"/>
      <!-- hinge line at x = -0.1; positive angle swings the free edge away from the robot (+y) -->
      <body name="door" pos="-0.1 0 0">
        <joint name="hinge" type="hinge" axis="0 0 1" range="0 1.5" stiffness="0.25" springref="0" damping="0.13" armature="0.005"/>
        <geom name="panel" type="box" size="0.1 0.01 0.125" pos="0.1 0 0.13" mass="0.8" rgba="0.55 0.38 0.22 1" group="2"/>
        <!-- a short arm out from the panel to the handle, at the handle's height -->
        <geom name="standoff" type="box" size="0.004 0.026 0.004" pos="0.17 -0.035 0.185" mass="0.02" rgba="0.7 0.7 0.72 1" group="2"/>
        <!-- the handle: a short vertical post (a knob 1 cm thick, 1.2 cm tall) on the arm's end, entered from the front (-y) -->
        <geom name="handle" type="capsule" fromto="0.17 -0.06 0.184 0.17 -0.06 0.186" size="0.005" mass="0.05" rgba="0.9 0.15 0.1 1" group="3"/>
        <site name="handle" pos="0.17 -0.06 0.185" size="0.004"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="stop" geom2="handle" solref="0.01 1"/>
    <pair geom1="pad_l" geom2="handle" solref="0.01 1" friction="2 2 0.005 0.0001 0.0001"/>
    <pair geom1="pad_r" geom2="handle" solref="0.01 1" friction="2 2 0.005 0.0001 0.0001"/>
  </contact>

  <actuator>
    <!-- ctrl = commanded Cartesian velocity; forcerange makes pushing into things jam, not teleport -->
    <velocity name="vx" joint="gx" kv="3000" forcerange="-25 25"/>
    <velocity name="vy" joint="gy" kv="3000" forcerange="-25 25"/>
    <velocity name="vz" joint="gz" kv="3000" forcerange="-25 25"/>
    <position name="finger_l" joint="finger_l" kp="1000" ctrlrange="0 0.01"/>
    <position name="finger_r" joint="finger_r" kp="1000" ctrlrange="0 0.01"/>
  </actuator>
</mujoco>
