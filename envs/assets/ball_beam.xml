<!-- Ball on a beam of §2.9.5. The beam (1 m, 1 kg, inertia m L^2/12 about its
     centre) turns about a hinge at its centre (qpos[0] = beam angle, positive
     raises the +x end) driven by a PD position servo. The ball (0.1 kg, radius
     2 cm) rolls along the beam on a slide joint (qpos[1]) through the pivot line;
     armature = 2/5 of its mass adds the rolling inertia, so it accelerates at
     (5/7)(x w^2 - g sin(angle)) like a rolling solid sphere. End stops at +-0.48 m.
     No contacts. The task overrides masses, gains, limits and timestep. -->
<mujoco model="ball_beam">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="beam">
      <joint name="beam" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.0001 0.083333333 0.083333333"/>
      <geom name="beam" type="capsule" fromto="-0.5 0 -0.03 0.5 0 -0.03" size="0.01"
            contype="0" conaffinity="0" mass="0"/>
      <body name="ball">
        <joint name="ball" type="slide" axis="1 0 0" range="-0.48 0.48" armature="0.04"/>
        <geom name="ball" type="sphere" size="0.02" mass="0.1" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="beam" joint="beam" kp="20" kv="2" forcerange="-10 10"/>
  </actuator>
</mujoco>
