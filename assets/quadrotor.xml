<!--
  Quadrotor template. The builder (mjsim/model.py) sizes the rotor discs so
  that the four discs total the UAV's rotor disc area A_j, places them on the
  arms in an X configuration, sizes the fluid-drag sphere so that its drag is
  0.5 rho (d s A_j) V^2 as in eq. (7), and sets the thrust limits and reaction
  torques. The sizes here are placeholders, overwritten per UAV.

  Actuation: four rotor thrust actuators, each pushing along the body z axis
  at its rotor site with the rotor's reaction torque (gear[5] = s_k c; rotors 0
  and 2 spin one way, 1 and 3 the other). With actuation="wrench" (the
  default, see mjsim/model.py) the builder replaces them by their exact
  resultant on the rigid body, a collective thrust along body z at the centre
  ("thrust" site) and body-frame roll, pitch and yaw torques on the free
  joint, because four site transmissions per UAV add about 40 us to a 20-UAV
  mj_step (123 us vs 83 us); the per-rotor thrusts then live in the mixer and
  the energy model.
-->
<mujoco model="quadrotor">
  <default>
    <!-- Visual geoms never collide; the one "hull" geom does (see below). -->
    <geom contype="0" conaffinity="0" condim="1" rgba="0.2 0.2 0.25 1"/>
    <site group="5"/>
  </default>
  <worldbody>
    <body name="core">
      <!-- Collision hull: a sphere enclosing the rotors (sphere-box contacts are
           analytic, hence cheap). It meets buildings (conaffinity 1) but never
           another UAV (contype 1, conaffinity 0). -->
      <geom name="hull" type="sphere" size="0.53" mass="0" contype="1" conaffinity="0"
            group="3" rgba="1 1 1 0.1"/>
      <!-- Avionics and battery: 1.24 kg of the 2.04 kg airframe. -->
      <geom name="fuselage" type="box" size="0.12 0.09 0.05" mass="1.24" rgba="0.85 0.45 0.1 1"/>
      <!-- Fuselage drag body for MuJoCo's ellipsoid fluid model: blunt drag only. -->
      <geom name="drag" type="sphere" size="0.071" mass="0" contype="0" conaffinity="0" group="3"
            fluidshape="ellipsoid" fluidcoef="0.5 0 0 0 0" rgba="0.5 0.5 0.9 0.3"/>
      <!-- Two crossed arms (0.08 kg each) carrying the motors + propellers
           (0.16 kg each) at 45 + 90 k degrees. -->
      <geom name="arm0" type="capsule" size="0.012" fromto="0.25 0.25 0 -0.25 -0.25 0" mass="0.08"/>
      <geom name="arm1" type="capsule" size="0.012" fromto="-0.25 0.25 0 0.25 -0.25 0" mass="0.08"/>
      <geom name="rotor0" type="cylinder" size="0.205 0.008" pos="0.25 0.25 0.03" mass="0.16" rgba="0.1 0.6 0.9 0.6"/>
      <geom name="rotor1" type="cylinder" size="0.205 0.008" pos="-0.25 0.25 0.03" mass="0.16" rgba="0.9 0.2 0.2 0.6"/>
      <geom name="rotor2" type="cylinder" size="0.205 0.008" pos="-0.25 -0.25 0.03" mass="0.16" rgba="0.9 0.2 0.2 0.6"/>
      <geom name="rotor3" type="cylinder" size="0.205 0.008" pos="0.25 -0.25 0.03" mass="0.16" rgba="0.1 0.6 0.9 0.6"/>
      <site name="rotor0" pos="0.25 0.25 0.03"/>
      <site name="rotor1" pos="-0.25 0.25 0.03"/>
      <site name="rotor2" pos="-0.25 -0.25 0.03"/>
      <site name="rotor3" pos="0.25 -0.25 0.03"/>
      <site name="thrust" pos="0 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <general name="thrust0" site="rotor0" gear="0 0 1 0 0 0.0144" ctrlrange="0 12.5"/>
    <general name="thrust1" site="rotor1" gear="0 0 1 0 0 -0.0144" ctrlrange="0 12.5"/>
    <general name="thrust2" site="rotor2" gear="0 0 1 0 0 0.0144" ctrlrange="0 12.5"/>
    <general name="thrust3" site="rotor3" gear="0 0 1 0 0 -0.0144" ctrlrange="0 12.5"/>
  </actuator>
</mujoco>
