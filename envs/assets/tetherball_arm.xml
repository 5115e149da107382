<!-- Robot tetherball (thesis §2.9.1, Fig 2.4a): a 3-joint arm with a spherical
     striker, a ball on a rope hung from the ceiling in front of a pole, and the
     pole on the line robot - ball - pole (the y axis). Units: m, kg, s, rad.
     The rope is a chain of 12 capsules (0.1 m each) with damped ball joints, so
     it can wrap around the pole. Contacts exist only between rope and pole,
     ball and pole, rope or ball and ceiling, striker and ball
     (contype/conaffinity bits):
       pole, ceiling  contype 1, conaffinity 0
       rope    contype 0, conaffinity 1
       ball    contype 0, conaffinity 3
       striker contype 2, conaffinity 0
     The arm is gravity compensated and tracks joint reference trajectories
     with PD servos (one position and one velocity actuator per joint). -->
<mujoco model="tetherball_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0" friction="0.3 0.005 0.0001"/>
    <default class="rope">
      <joint type="ball" damping="0.005" armature="0.0005"/>
      <geom type="capsule" size="0.01" mass="0.01" conaffinity="1"/>
    </default>
    <default class="ball">
      <geom type="sphere" size="0.07" mass="0.15" conaffinity="3"/>
    </default>
    <default class="arm">
      <joint type="hinge" damping="0.5" armature="0.01"/>
      <geom type="capsule" rgba="0.6 0.6 0.7 1"/>
    </default>
    <default class="servo_p">
      <position kp="5000"/>
    </default>
    <default class="servo_v">
      <velocity kv="150"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0.5 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.8 0.8 0.8 1"/>
    <geom name="ceiling" type="plane" pos="0 0 2.32" zaxis="0 0 -1" size="3 3 0.1" contype="1" rgba="0.9 0.9 0.9 0.2"/>
    <geom name="pole" type="capsule" fromto="0 1.4 0 0 1.4 2.5" size="0.04" contype="1" rgba="0.3 0.3 0.3 1"/>
    <body name="anchor" pos="0 0.85 2.3">
    <body name="rope0" pos="0 0 0">
      <joint name="rope0" class="rope"/>
      <geom name="rope0" class="rope" fromto="0 0 0 0 0 -0.1"/>
      <body name="rope1" pos="0 0 -0.1">
        <joint name="rope1" class="rope"/>
        <geom name="rope1" class="rope" fromto="0 0 0 0 0 -0.1"/>
        <body name="rope2" pos="0 0 -0.1">
          <joint name="rope2" class="rope"/>
          <geom name="rope2" class="rope" fromto="0 0 0 0 0 -0.1"/>
          <body name="rope3" pos="0 0 -0.1">
            <joint name="rope3" class="rope"/>
            <geom name="rope3" class="rope" fromto="0 0 0 0 0 -0.1"/>
            <body name="rope4" pos="0 0 -0.1">
              <joint name="rope4" class="rope"/>
              <geom name="rope4" class="rope" fromto="0 0 0 0 0 -0.1"/>
              <body name="rope5" pos="0 0 -0.1">
                <joint name="rope5" class="rope"/>
                <geom name="rope5" class="rope" fromto="0 0 0 0 0 -0.1"/>
                <body name="rope6" pos="0 0 -0.1">
                  <joint name="rope6" class="rope"/>
                  <geom name="rope6" class="rope" fromto="0 0 0 0 0 -0.1"/>
                  <body name="rope7" pos="0 0 -0.1">
                    <joint name="rope7" class="rope"/>
                    <geom name="rope7" class="rope" fromto="0 0 0 0 0 -0.1"/>
                    <body name="rope8" pos="0 0 -0.1">
                      <joint name="rope8" class="rope"/>
                      <geom name="rope8" class="rope" fromto="0 0 0 0 0 -0.1"/>
                      <body name="rope9" pos="0 0 -0.1">
                        <joint name="rope9" class="rope"/>
                        <geom name="rope9" class="rope" fromto="0 0 0 0 0 -0.1"/>
                        <body name="rope10" pos="0 0 -0.1">
                          <joint name="rope10" class="rope"/>
                          <geom name="rope10" class="rope" fromto="0 0 0 0 0 -0.1"/>
                          <body name="rope11" pos="0 0 -0.1">
                            <joint name="rope11" class="rope"/>
                            <geom name="rope11" class="rope" fromto="0 0 0 0 0 -0.1"/>
                            <geom name="ball" class="ball" pos="0 0 -0.17"/>
                            <site name="ball" pos="0 0 -0.17"/>
                          </body>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    </body>
    <body name="arm_base" pos="0 0.2 1.0" gravcomp="1">
      <joint name="yaw" class="arm" axis="0 0 1"/>
      <geom class="arm" fromto="0 0 -1.0 0 0 0" size="0.05" mass="2"/>
      <body name="upper_arm" gravcomp="1">
        <joint name="shoulder" class="arm" axis="1 0 0"/>
        <geom class="arm" fromto="0 0 0 0 0.45 0" size="0.03" mass="1.0"/>
        <body name="forearm" pos="0 0.45 0" gravcomp="1">
          <joint name="elbow" class="arm" axis="1 0 0"/>
          <geom class="arm" fromto="0 0 0 0 0.45 0" size="0.025" mass="0.6"/>
          <geom name="striker" type="sphere" pos="0 0.45 0" size="0.06" mass="0.2" contype="2" rgba="0.8 0.2 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="yaw_p" class="servo_p" joint="yaw"/>
    <position name="shoulder_p" class="servo_p" joint="shoulder"/>
    <position name="elbow_p" class="servo_p" joint="elbow"/>
    <velocity name="yaw_v" class="servo_v" joint="yaw"/>
    <velocity name="shoulder_v" class="servo_v" joint="shoulder"/>
    <velocity name="elbow_v" class="servo_v" joint="elbow"/>
  </actuator>
  <sensor>
    <framepos name="ball_pos" objtype="site" objname="ball"/>
    <framelinvel name="ball_vel" objtype="site" objname="ball"/>
  </sensor>
</mujoco>
