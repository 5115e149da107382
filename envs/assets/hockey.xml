<!-- Robot hockey pucks of §2.9.3, top view of the table (plane z = 0), robot base
     at the origin, shots along +x. Each puck is a sphere (MJX collides cylinders
     through slow SDF code) on slide x/y/z + hinge z: it cannot roll, so it slides
     with Coulomb friction (elliptic cone) and decelerates at mu g. The puck-puck
     contact pair has a stiff, lightly damped solref so an impact transfers
     momentum like a partly elastic collision. The task overrides friction,
     timestep and solver iterations. Both bodies sit at the origin, so qpos are
     world coordinates: (x, y, z, spin) of the control puck, then of the target. -->
<mujoco model="hockey">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="elliptic" iterations="10"
          ls_iterations="10" gravity="0 0 -9.81"/>
  <default>
    <geom condim="3"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="4 4 0.1" friction="0.1 0.005 0.0001"/>
    <body name="control">
      <joint name="control_x" type="slide" axis="1 0 0"/>
      <joint name="control_y" type="slide" axis="0 1 0"/>
      <joint name="control_z" type="slide" axis="0 0 1"/>
      <joint name="control_spin" type="hinge" axis="0 0 1"/>
      <geom name="control" type="sphere" size="0.04" mass="0.2" friction="0.1 0.005 0.0001"/>
    </body>
    <body name="target">
      <joint name="target_x" type="slide" axis="1 0 0"/>
      <joint name="target_y" type="slide" axis="0 1 0"/>
      <joint name="target_z" type="slide" axis="0 0 1"/>
      <joint name="target_spin" type="hinge" axis="0 0 1"/>
      <geom name="target" type="sphere" size="0.04" mass="0.2" friction="0.1 0.005 0.0001"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="control" geom2="target" condim="3" friction="0.05 0.05 0.005 0.0001 0.0001"
          solref="0.02 0.3"/>
  </contact>
</mujoco>
