<!-- Cart-pole of Tedrake's Underactuated Robotics notes: a 10 kg cart on a frictionless bounded track and a
     1 kg point mass at the end of a massless 0.5 m rod. Pole angle 0 = hanging down; the hinge axis is -y so
     that a positive angle swings the mass towards +x, as in the textbook equations of motion. -->
<mujoco model="cartpole_swingup">
  <compiler angle="radian" inertiafromgeom="false"/>
  <!-- RK4 keeps the frictionless, undamped system energy-conserving to high accuracy at this step size. -->
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81"/>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.95 0.95 0.97" rgb2="0.7 0.74 0.8" width="64" height="64"/>
  </asset>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <joint damping="0" armature="0" frictionloss="0"/>
    <!-- Geoms are visual only: the dynamics come from the explicit inertials, and nothing collides. -->
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light name="light" pos="0 -2 4" dir="0 0.4 -1"/>
    <camera name="side" pos="0 -4.8 0.1" xyaxes="1 0 0 0 0 1"/>
    <geom name="track" type="box" pos="0 0 -0.06" size="2.15 0.02 0.02" rgba="0.4 0.4 0.45 1"/>
    <geom name="stop_left" type="box" pos="-2.2 0 0" size="0.05 0.05 0.15" rgba="0.6 0.2 0.2 1"/>
    <geom name="stop_right" type="box" pos="2.2 0 0" size="0.05 0.05 0.15" rgba="0.6 0.2 0.2 1"/>
    <body name="cart">
      <!-- The joint limit is the track's end stop: a wall at |x| = 2 m. -->
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-2 2"/>
      <inertial pos="0 0 0" mass="10" diaginertia="1 1 1"/>
      <geom name="cart" type="box" size="0.15 0.08 0.05" rgba="0.2 0.45 0.7 1"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 -1 0"/>
        <!-- A point mass: the tiny rotational inertia (MuJoCo needs a positive one) adds 4e-6 of m l². -->
        <inertial pos="0 0 -0.5" mass="1" diaginertia="1e-6 1e-6 1e-6"/>
        <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.015" rgba="0.8 0.6 0.2 1"/>
        <geom name="mass" type="sphere" pos="0 0 -0.5" size="0.06" rgba="0.8 0.3 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- gear is the force limit in N (overridden by the env's force_limit argument). -->
    <motor name="force" joint="slider" gear="100" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
