<!-- Unitree A1, written for warp_biped from Unitree's published URDF numbers (docs/design.md, "The robot").
     Frames as in the URDF: trunk x forward, y left, z up. Legs FR, FL, RR, RL; joints hip (x), thigh (y), calf (y).
     The feet are separate bodies welded to the calves (no joint), so the model has 19 joint coordinates and
     18 DoFs. Motors carry the effort limits; warp_biped computes PD torques itself and clips them to these ranges.
     Armature 0.01 kg m^2 stands for the reflected rotor inertia (not in the URDF).
     Calf boxes end 0.02 m short of the foot centre (the reference's 0.2 m box reaches into the foot ball), so a
     foot pressed a few mm into the ground does not register as a calf contact (a termination).
     Elliptic friction cones: pyramidal ones soften the normal direction as friction grows (feet sank 30 mm at 2.75). -->
<mujoco model="a1">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="elliptic">
    <!-- no joint has damping, stiffness or friction loss: switched off, their kernels do not run in mujoco_warp -->
    <flag frictionloss="disable" spring="disable" damper="disable"/>
  </option>
  <!-- Robot geoms have priority 1, so a contact takes the robot's friction: per-world ground friction is
       randomized on the robot's geoms, since the ground is shared by all worlds. -->

  <default>
    <joint type="hinge" armature="0.01" damping="0" frictionloss="0"/>
    <default class="hip">
      <joint axis="1 0 0" range="-0.802851 0.802851" actuatorfrcrange="-20 20"/>
      <motor ctrlrange="-20 20"/>
    </default>
    <default class="thigh">
      <joint axis="0 1 0" range="-1.047198 4.188790" actuatorfrcrange="-55 55"/>
      <motor ctrlrange="-55 55"/>
    </default>
    <default class="calf">
      <joint axis="0 1 0" range="-2.696534 -0.916298" actuatorfrcrange="-55 55"/>
      <motor ctrlrange="-55 55"/>
    </default>
    <default class="collision">
      <geom contype="1" conaffinity="0" condim="3" priority="1" friction="1.0 0.005 0.0001" density="0" rgba="0.3 0.3 0.35 1"/>
    </default>
    <default class="foot">
      <geom contype="1" conaffinity="0" condim="3" priority="1" friction="1.0 0.005 0.0001" density="0" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.35">
      <freejoint name="root"/>
      <inertial pos="0.012731 0.002186 0.000515" mass="4.713" fullinertia="0.01683993 0.056579028 0.064713601 8.3902e-05 0.000597679 2.5134e-05"/>
      <geom name="trunk" class="collision" type="box" size="0.1335 0.097 0.057"/>
      <site name="imu" pos="0 0 0" size="0.01"/>

      <body name="FR_hip" pos="0.183 -0.047 0">
        <inertial pos="-0.003311 -0.000635 3.1e-05" mass="0.696" fullinertia="0.000469246 0.00080749 0.000552929 9.409e-06 -3.42e-07 4.66e-07"/>
        <joint name="FR_hip_joint" class="hip"/>
        <geom name="FR_hip" class="collision" type="cylinder" size="0.046 0.02" quat="0.70710678 0.70710678 0 0"/>
        <body name="FR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" fullinertia="0.005529065 0.005139339 0.001367788 -4.825e-06 0.000343869 -2.2448e-05"/>
          <joint name="FR_thigh_joint" class="thigh"/>
          <geom name="FR_thigh" class="collision" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" quat="0.70710678 0 0.70710678 0"/>
          <body name="FR_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.166" fullinertia="0.002997972 0.003014022 3.2426e-05 0 -0.000141163 0"/>
            <joint name="FR_calf_joint" class="calf"/>
            <geom name="FR_calf" class="collision" type="box" size="0.09 0.008 0.008" pos="0 0 -0.09" quat="0.70710678 0 0.70710678 0"/>
            <body name="FR_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="FR_foot" class="foot" type="sphere" size="0.02"/>
              <site name="FR_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
      <body name="FL_hip" pos="0.183 0.047 0">
        <inertial pos="-0.003311 0.000635 3.1e-05" mass="0.696" fullinertia="0.000469246 0.00080749 0.000552929 -9.409e-06 -3.42e-07 -4.66e-07"/>
        <joint name="FL_hip_joint" class="hip"/>
        <geom name="FL_hip" class="collision" type="cylinder" size="0.046 0.02" quat="0.70710678 0.70710678 0 0"/>
        <body name="FL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" fullinertia="0.005529065 0.005139339 0.001367788 4.825e-06 0.000343869 2.2448e-05"/>
          <joint name="FL_thigh_joint" class="thigh"/>
          <geom name="FL_thigh" class="collision" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" quat="0.70710678 0 0.70710678 0"/>
          <body name="FL_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.166" fullinertia="0.002997972 0.003014022 3.2426e-05 0 -0.000141163 0"/>
            <joint name="FL_calf_joint" class="calf"/>
            <geom name="FL_calf" class="collision" type="box" size="0.09 0.008 0.008" pos="0 0 -0.09" quat="0.70710678 0 0.70710678 0"/>
            <body name="FL_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="FL_foot" class="foot" type="sphere" size="0.02"/>
              <site name="FL_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.183 -0.047 0">
        <inertial pos="0.003311 -0.000635 3.1e-05" mass="0.696" fullinertia="0.000469246 0.00080749 0.000552929 -9.409e-06 3.42e-07 4.66e-07"/>
        <joint name="RR_hip_joint" class="hip"/>
        <geom name="RR_hip" class="collision" type="cylinder" size="0.046 0.02" quat="0.70710678 0.70710678 0 0"/>
        <body name="RR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" fullinertia="0.005529065 0.005139339 0.001367788 -4.825e-06 0.000343869 -2.2448e-05"/>
          <joint name="RR_thigh_joint" class="thigh"/>
          <geom name="RR_thigh" class="collision" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" quat="0.70710678 0 0.70710678 0"/>
          <body name="RR_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.166" fullinertia="0.002997972 0.003014022 3.2426e-05 0 -0.000141163 0"/>
            <joint name="RR_calf_joint" class="calf"/>
            <geom name="RR_calf" class="collision" type="box" size="0.09 0.008 0.008" pos="0 0 -0.09" quat="0.70710678 0 0.70710678 0"/>
            <body name="RR_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="RR_foot" class="foot" type="sphere" size="0.02"/>
              <site name="RR_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.183 0.047 0">
        <inertial pos="0.003311 0.000635 3.1e-05" mass="0.696" fullinertia="0.000469246 0.00080749 0.000552929 9.409e-06 3.42e-07 -4.66e-07"/>
        <joint name="RL_hip_joint" class="hip"/>
        <geom name="RL_hip" class="collision" type="cylinder" size="0.046 0.02" quat="0.70710678 0.70710678 0 0"/>
        <body name="RL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" fullinertia="0.005529065 0.005139339 0.001367788 4.825e-06 0.000343869 2.2448e-05"/>
          <joint name="RL_thigh_joint" class="thigh"/>
          <geom name="RL_thigh" class="collision" type="box" size="0.1 0.01225 0.017" pos="0 0 -0.1" quat="0.70710678 0 0.70710678 0"/>
          <body name="RL_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.166" fullinertia="0.002997972 0.003014022 3.2426e-05 0 -0.000141163 0"/>
            <joint name="RL_calf_joint" class="calf"/>
            <geom name="RL_calf" class="collision" type="box" size="0.09 0.008 0.008" pos="0 0 -0.09" quat="0.70710678 0 0.70710678 0"/>
            <body name="RL_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="RL_foot" class="foot" type="sphere" size="0.02"/>
              <site name="RL_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FR_hip" joint="FR_hip_joint" class="hip"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="thigh"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="calf"/>
    <motor name="FL_hip" joint="FL_hip_joint" class="hip"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="thigh"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="calf"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="hip"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="thigh"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="calf"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="hip"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="thigh"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="calf"/>
  </actuator>

  <sensor>
    <framequat name="trunk_quat" objtype="site" objname="imu"/>
    <gyro name="trunk_gyro" site="imu"/>
    <accelerometer name="trunk_acc" site="imu"/>
    <velocimeter name="trunk_vel" site="imu"/>
    <touch name="FR_foot_touch" site="FR_foot_site"/>
    <touch name="FL_foot_touch" site="FL_foot_site"/>
    <touch name="RR_foot_touch" site="RR_foot_site"/>
    <touch name="RL_foot_touch" site="RL_foot_site"/>
  </sensor>
</mujoco>
