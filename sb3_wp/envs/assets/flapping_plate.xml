<!--
  A rigid plate heaved vertically in water and free to spin about a vertical axis through its centre
  (Roberts & Tedrake 2008, Fig. 4; after the rig of Vandenberghe, Zhang and Childress 2004).

  Span along x (radial), chord along y (the direction the plate travels when it spins), thickness
  along z (the heave direction). MuJoCo's ellipsoid fluid model computes each geom's forces from the
  velocity of that geom's centre, so the plate is four spanwise segments on one body: a single geom
  centred on the spin axis would see no forward flow and produce no thrust.
  fluidcoef = blunt drag, slender drag, angular drag, Kutta lift, Magnus lift.
-->
<mujoco model="flapping_plate">
  <compiler angle="radian"/>
  <!-- Water at room temperature. The weight of carriage and plate is carried by the rig, not by the
       heave drive, so gravity is left out: the drive's work is then all hydrodynamic and inertial. -->
  <option timestep="0.0005" integrator="implicitfast" density="1000" viscosity="0.001" gravity="0 0 0"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="segment">
      <!-- Aluminium plate, 2 mm thick. -->
      <geom type="box" size="0.0375 0.04 0.001" density="2700" fluidshape="ellipsoid"
            fluidcoef="0.5 0.25 1.5 1.0 1.0" rgba="0.8 0.8 0.85 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -0.5 1" dir="0 0.5 -1"/>
    <camera name="side" pos="0 -0.6 0.3" xyaxes="1 0 0 0 0.45 0.9"/>
    <geom name="shaft" type="cylinder" size="0.004 0.15" pos="0 0 0.15" rgba="0.3 0.3 0.3 1" mass="0"/>
    <body name="carriage">
      <joint name="heave" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
      <body name="plate">
        <!-- Bearing: Coulomb friction gives the start threshold of the real rig (and an efficiency
             optimum at finite amplitude); without it the efficiency grows as the amplitude shrinks. -->
        <joint name="spin" type="hinge" axis="0 0 1" frictionloss="0.002"/>
        <geom class="segment" pos="-0.1125 0 0"/>
        <geom class="segment" pos="-0.0375 0 0"/>
        <geom class="segment" pos="0.0375 0 0"/>
        <geom class="segment" pos="0.1125 0 0"/>
        <geom name="marker" type="box" size="0.004 0.041 0.0012" pos="0.14 0 0" rgba="0.8 0.2 0.2 1" mass="0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Heave drive: a stiff position servo on the carriage; its target is low-pass filtered so that
         piecewise-constant targets from the controller move the plate smoothly. -->
    <position name="heave" joint="heave" kp="2000" kv="40" timeconst="0.01" ctrlrange="-0.1 0.1"/>
  </actuator>

  <sensor>
    <actuatorfrc name="heave_force" actuator="heave"/>
    <jointvel name="heave_velocity" joint="heave"/>
    <jointpos name="spin_angle" joint="spin"/>
    <jointvel name="spin_rate" joint="spin"/>
  </sensor>
</mujoco>
