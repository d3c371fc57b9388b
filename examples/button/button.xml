<!-- Button press: a floating 3-DoF pusher with a wrist depth camera presses a small spring-loaded
     button set in a panel. Geom groups: 0 table, 1 pusher (the camera does not see it), 2 panel and
     button. Every contact comes from the two explicit <pair>s below (contype/conaffinity 0 elsewhere),
     so MJX carries two contact slots. No cylinders: mjx.ray cannot see them. -->
<mujoco model="button">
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
    <geom name="table" type="plane" size="0.4 0.4 0.01" rgba="0.75 0.75 0.72 1" group="0"/>

    <!-- TCP (the bottom of the tip) sits at qpos[0:3] of the three slide joints -->
    <body name="pusher" pos="0 0 0" gravcomp="1">
      <joint name="px" type="slide" axis="1 0 0" damping="1"/>
      <joint name="py" type="slide" axis="0 1 0" damping="1"/>
      <joint name="pz" type="slide" axis="0 0 1" damping="1"/>
      <!-- a 3 mm ball tip: on the 10 mm cap it presses the button only within ~7.5 mm of its centre per axis -->
      <geom name="tip" type="sphere" size="0.003" pos="0 0 0.003" mass="0.02" rgba="0.2 0.7 0.3 1" group="1"/>
      <geom name="rod" type="capsule" fromto="0 0 0.006 0 0 0.04" size="0.004" mass="0.1" rgba="0.25 0.25 0.28 1" group="1"/>
      <!-- heavy, so the velocity servos stay stable once their force saturates (kv dt / m about 1) -->
      <geom name="palm" type="box" size="0.02 0.02 0.008" pos="0 0 0.048" mass="1.2" rgba="0.25 0.25 0.28 1" group="1"/>
      <site name="tcp" pos="0 0 0" size="0.002"/>
      <!-- eye in hand, on the rod's axis 5 cm above the TCP, looking straight down (image up = +y) -->
      <camera name="wrist_cam" pos="0 0 0.05" fovy="50"/>
    </body>

    <!-- the panel's body_pos is set per episode (the env swaps it into the mjx.Model it steps); its
         origin is the panel's top face, and the panel reaches 8 cm down, below the table at every height -->
    <body name="panel" pos="0 0 0.05">
      <geom name="housing" type="box" size="0.02 0.02 0.04" pos="0 0 -0.04" rgba="0.3 0.35 0.55 1" group="2"/>
      <body name="button" pos="0 0 0" gravcomp="1">
        <!-- pressed is negative; a light return spring holds the cap up; the travel ends with the cap
             flush with the panel, where the tip meets the panel too -->
        <joint name="button" type="slide" axis="0 0 1" range="-0.005 0" stiffness="50" damping="1" armature="0.05"/>
        <!-- a 10 mm square cap standing 5 mm proud of the panel -->
        <geom name="cap" type="box" size="0.005 0.005 0.006" pos="0 0 -0.001" mass="0.02" rgba="0.85 0.2 0.15 1" group="2"/>
        <site name="target" pos="0 0 0.005" size="0.002"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="tip" geom2="cap"/>
    <pair geom1="tip" geom2="housing"/>
  </contact>

  <actuator>
    <!-- ctrl = commanded Cartesian velocity; forcerange makes pushing into things jam, not teleport -->
    <velocity name="vx" joint="px" kv="300" forcerange="-25 25"/>
    <velocity name="vy" joint="py" kv="300" forcerange="-25 25"/>
    <velocity name="vz" joint="pz" kv="300" forcerange="-25 25"/>
  </actuator>
</mujoco>
