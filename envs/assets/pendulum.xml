<!-- Pendulum of §2.9.4: point mass 10 kg at 0.5 m on a hinge (qpos 0 = upright),
     viscous joint friction 0.2 N m s/rad, torque motor limited to 30 N m.
     The task overrides mass, length, friction, torque limit and timestep. -->
<mujoco model="pendulum">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.2"/>
      <inertial pos="0 0 0.5" mass="10" diaginertia="1e-9 1e-9 1e-9"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 0.5" size="0.01"
            contype="0" conaffinity="0" mass="0"/>
      <geom name="bob" type="sphere" pos="0 0 0.5" size="0.04"
            contype="0" conaffinity="0" mass="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrlrange="-30 30"/>
  </actuator>
</mujoco>
