<!--
  DARwIn-OP humanoid, written for mjxgp from published numbers only (no file of the sources
  below was copied). Sources:
    [K] ROBOTIS DARwIn-OP walking framework, Kinematics.cpp: LEG_SIDE_OFFSET 37.0 mm,
        THIGH_LENGTH 93.0 mm, CALF_LENGTH 93.0 mm, ANKLE_LENGTH 33.5 mm.
    [W] Cyberbotics Webots Darwin-op.proto (numbers only): link masses, hip anchors
        (+-0.037, -0.1222, -0.005) m from the body origin, foot box 0.066 x 0.013 x 0.105 m,
        MX-28 maxTorque 2.5 N m, maxVelocity 12.26 rad/s, dampingConstant 0.002,
        staticFriction 0.025 N m.
    [H] HumaRobotics darwin_description URDF (BSD): hip yaw 28.652 mm above hip roll.
    [B] bit-bots robotis_op_common darwin leg xacro (BSD): joint limits.
    [P] MuJoCo Playground OP3: MJX solver settings for a robot of this class.
  Total mass 2.925 kg, as the Webots model sums to.

  Frames and units: metres, radians, kilograms. World z is up, forward is +x, lateral +y
  (left). The paper calls forward "z" and lateral "x".

  Joint sign convention (ours; [B]'s left and right legs mirror each other, so we mirror the
  axes instead and both legs share one set of ranges): for each leg
    hip_yaw   + turns the toes outward        hip_roll  + moves the foot outward
    hip_pitch + swings the thigh forward      knee      + bends the knee
    ankle_pitch, ankle_roll: the feet stay parallel to the ground when
    ankle_pitch = knee - hip_pitch and ankle_roll = -hip_roll (mjxgp.sim.cpg uses this).
  Ranges are [B]'s, mapped to this convention, taking the narrower side where left and right
  differ by a few hundredths.

  Contact with the ground: for MJX speed only 4 small spheres under each sole touch the
  ground, each through an explicit <pair> with its own ground plane. The 8 planes sit on mocap bodies that the
  simulation places, at every physics step, tangent to the terrain height h(x) under their
  sphere (mjxgp/sim/terrain.py): for a terrain that varies smoothly along x this is the same
  contact as a heightfield (curvature radius >= 0.9 m against 5 mm spheres) at the cost of a
  plane. Falls are detected from the torso pose, not from contacts.

  Leg self-collision (issue 10): without it evolved gaits crossed their legs through each other.
  Explicit <pair>s, left against right: thigh-thigh, shank-shank, thigh-shank both ways
  (capsule-capsule, 1 contact each in MJX), shank-foot both ways (capsule-box, 2 each) and
  foot-foot (box-box, 4): 12 contact slots, 7 pairs, the leg's own visual geoms (the foot box
  is [W]'s; box-box is MJX's dearest test, but timed it added about 2 % to a step, see
  BENCHMARKS.md, and a capsule would leave most of the sole's width uncovered). Left out:
  thigh against foot (11 cm apart standing; a foot reaches the other thigh only after the
  shanks have met), the hip links, arms, torso and head (they stay non-colliding). condim 1 (frictionless): leg-leg contact is to forbid interpenetration, and
  MJX pays for every allocated contact at every step whether touching or not, so 1 row each
  instead of 4 for pyramidal friction (condim 3). Clearances: 24 mm foot-foot, 30 mm thigh-
  thigh, 34 mm shank-shank with the legs straight or crouched; touching needs toes turned in or
  the hip rolls moved inward (both at -0.48 rad the thighs overlap by 44 mm).

  Servo (every joint is a ROBOTIS Dynamixel MX-28): a DC motor's torque-speed line,
    tau = clip(kp (ctrl - q), +-2.5) - b qdot - friction,
  which is native MuJoCo (position actuator with forcerange, joint damping, frictionloss), so
  MuJoCo C and MJX simulate the same servo.
    kp 20 N m/rad: ours. The MX-28's P gain is a firmware register (PWM per encoder tick), not a
      torque gain; 20 is the order of [P]'s OP3 (21.1) and saturates at 0.125 rad of error.
    forcerange +-2.5 N m: stall torque [W].
    damping 0.2019 N m s/rad = back-EMF 0.1999 + viscous 0.002 ([W] dampingConstant). The
      back-EMF term is chosen so that the line passes through the published no-load speed with
      the friction included: (2.5 - 0.025) / 12.26 = 0.2019, so a servo at full error with no
      load turns at 12.26 rad/s ([W] maxVelocity; measured in BENCHMARKS.md). Taking 2.5 / 12.26
      = 0.204 for back-EMF alone would put the no-load speed at 12.0 rad/s instead.
    frictionloss 0.025 N m: static friction [W] (in MJX too: one constraint row per joint).
    armature 0.01 kg m^2: not published. It stands for the motor rotor's inertia reflected
      through the gearbox (rotor inertia times the gear ratio squared: of the order 1e-3 to
      1e-2 kg m^2 for a small coreless motor behind a ~200:1 train). The upper end is taken
      because with eulerdamp off the damping is integrated explicitly: b dt / I stays at 0.08
      even for a link of no inertia of its own, and the gait was tuned with this value.
-->
<mujoco model="darwin_op">
  <compiler angle="radian" autolimits="true"/>

  <!-- [P]: Newton with 1 iteration skips the solver loop under MJX; ls_iterations costs time
       linearly under vmap (no early exit), so 3 instead of [P]'s 5 (issue 16: it passed the
       fidelity check against 1 ms, 100/50 iterations; CG at 1 iteration did not, the robot
       falls); eulerdamp off. Checked against MuJoCo C at accurate settings in
       tests/test_sim_rollout.py and BENCHMARKS.md. -->
  <option timestep="0.004" iterations="1" ls_iterations="3" solver="Newton" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <!-- Every joint is an MX-28 servo; the header's "Servo" paragraph gives each value's
         source. kp 20 N m/rad (ours, [P]'s order), stall torque 2.5 N m [W] as forcerange;
         damping = back-EMF + viscous; frictionloss = static friction [W]; armature ours. -->
    <position kp="20" forcerange="-2.5 2.5" ctrllimited="false"/>
    <joint damping="0.2019" frictionloss="0.025" armature="0.01" limited="true"/>
    <default class="foot_contact">
      <geom type="sphere" size="0.005" rgba="0.9 0.3 0.2 1" friction="1.0 0.02 0.01"
            condim="3" solref="0.01 1"/>
    </default>
    <default class="leg_leg">
      <pair condim="1"/>
    </default>
    <default class="ground">
      <geom type="plane" size="0.05 0.05 0.01" rgba="0.3 0.5 0.3 0.4" condim="3"
            friction="1.0 0.02 0.01"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <!-- Visual floor only (contype 0): the contact surface is the mocap planes below. -->
    <geom name="floor_visual" type="plane" size="5 2 0.05" rgba="0.8 0.85 0.8 1"/>

    <!-- torso origin 0.3417 m above the soles with straight legs: 0.1222 [W] + 0.2195 [K] -->
    <body name="torso" pos="0 0 0.3417">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.045 0.06 0.06" pos="-0.01 0 0" mass="0.9756"/>
      <site name="imu" pos="-0.01 0 0" size="0.01"/>
      <body name="neck" pos="0 0 0.06">
        <joint name="head_pan" axis="0 0 1" range="-1.6 1.6"/>
        <geom type="cylinder" size="0.01 0.01" mass="0.0244"/>
        <body name="head" pos="0 0 0.02">
          <joint name="head_tilt" axis="0 -1 0" range="-0.7 0.9"/>
          <geom name="head" type="box" size="0.04 0.045 0.04" pos="0 0 0.04" mass="0.158"/>
        </body>
      </body>

      <!-- arms: shoulder pitch, shoulder roll, elbow; held by their servos at zero -->
      <body name="l_shoulder" pos="0 0.082 0.03">
        <joint name="l_shoulder_pitch" axis="0 -1 0" range="-3.14 3.14"/>
        <geom type="box" size="0.012 0.012 0.012" mass="0.0259"/>
        <body name="l_upper_arm" pos="0 0.015 0">
          <joint name="l_shoulder_roll" axis="1 0 0" range="-0.8 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.06" size="0.015" mass="0.1684"/>
          <body name="l_lower_arm" pos="0 0 -0.06">
            <joint name="l_elbow" axis="0 -1 0" range="-1.6 0.2"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.11" size="0.012" mass="0.0593"/>
          </body>
        </body>
      </body>
      <body name="r_shoulder" pos="0 -0.082 0.03">
        <joint name="r_shoulder_pitch" axis="0 -1 0" range="-3.14 3.14"/>
        <geom type="box" size="0.012 0.012 0.012" mass="0.0259"/>
        <body name="r_upper_arm" pos="0 -0.015 0">
          <joint name="r_shoulder_roll" axis="-1 0 0" range="-0.8 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.06" size="0.015" mass="0.1684"/>
          <body name="r_lower_arm" pos="0 0 -0.06">
            <joint name="r_elbow" axis="0 -1 0" range="-1.6 0.2"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.11" size="0.012" mass="0.0593"/>
          </body>
        </body>
      </body>

      <!-- left leg: hip yaw axis 37 mm to the side [K], 28.652 mm above hip roll [H] -->
      <body name="l_hip_yaw_link" pos="-0.005 0.037 -0.093548">
        <joint name="l_hip_yaw" axis="0 0 1" range="-0.66 2.42"/>
        <geom type="box" size="0.01 0.01 0.01" mass="0.0271"/>
        <body name="l_hip_roll_link" pos="0 0 -0.028652">
          <joint name="l_hip_roll" axis="1 0 0" range="-1.0 0.93"/>
          <geom type="box" size="0.02 0.02 0.012" mass="0.1671"/>
          <body name="l_thigh" pos="0 0 0">
            <joint name="l_hip_pitch" axis="0 -1 0" range="-0.45 1.68"/>
            <geom name="l_thigh" type="capsule" fromto="0 0 -0.01 0 0 -0.083" size="0.022" mass="0.119"/>
            <body name="l_shank" pos="0 0 -0.093">
              <joint name="l_knee" axis="0 1 0" range="0 2.25"/>
              <geom name="l_shank" type="capsule" fromto="0 0 -0.01 0 0 -0.083" size="0.02" mass="0.0703"/>
              <body name="l_ankle_link" pos="0 0 -0.093">
                <joint name="l_ankle_pitch" axis="0 -1 0" range="-1.22 1.22"/>
                <geom type="box" size="0.02 0.02 0.012" mass="0.1671"/>
                <body name="l_foot" pos="0 0 0">
                  <joint name="l_ankle_roll" axis="1 0 0" range="-1.02 0.6"/>
                  <!-- foot box 0.105 x 0.066 x 0.013 [W]; its sole is 33.5 mm below the ankle [K] -->
                  <geom name="l_foot" type="box" size="0.0525 0.033 0.0065" pos="0.01 0.008 -0.027"
                        mass="0.0794"/>
                  <geom name="l_toe_out" class="foot_contact" pos="0.055 0.036 -0.0285"/>
                  <geom name="l_toe_in" class="foot_contact" pos="0.055 -0.020 -0.0285"/>
                  <geom name="l_heel_out" class="foot_contact" pos="-0.035 0.036 -0.0285"/>
                  <geom name="l_heel_in" class="foot_contact" pos="-0.035 -0.020 -0.0285"/>
                  <site name="l_sole" type="box" size="0.06 0.04 0.012" pos="0.01 0.008 -0.0335"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- right leg: the mirror image of the left -->
      <body name="r_hip_yaw_link" pos="-0.005 -0.037 -0.093548">
        <joint name="r_hip_yaw" axis="0 0 -1" range="-0.66 2.42"/>
        <geom type="box" size="0.01 0.01 0.01" mass="0.0271"/>
        <body name="r_hip_roll_link" pos="0 0 -0.028652">
          <joint name="r_hip_roll" axis="-1 0 0" range="-1.0 0.93"/>
          <geom type="box" size="0.02 0.02 0.012" mass="0.1671"/>
          <body name="r_thigh" pos="0 0 0">
            <joint name="r_hip_pitch" axis="0 -1 0" range="-0.45 1.68"/>
            <geom name="r_thigh" type="capsule" fromto="0 0 -0.01 0 0 -0.083" size="0.022" mass="0.119"/>
            <body name="r_shank" pos="0 0 -0.093">
              <joint name="r_knee" axis="0 1 0" range="0 2.25"/>
              <geom name="r_shank" type="capsule" fromto="0 0 -0.01 0 0 -0.083" size="0.02" mass="0.0703"/>
              <body name="r_ankle_link" pos="0 0 -0.093">
                <joint name="r_ankle_pitch" axis="0 -1 0" range="-1.22 1.22"/>
                <geom type="box" size="0.02 0.02 0.012" mass="0.1671"/>
                <body name="r_foot" pos="0 0 0">
                  <joint name="r_ankle_roll" axis="-1 0 0" range="-1.02 0.6"/>
                  <geom name="r_foot" type="box" size="0.0525 0.033 0.0065" pos="0.01 -0.008 -0.027"
                        mass="0.0794"/>
                  <geom name="r_toe_out" class="foot_contact" pos="0.055 -0.036 -0.0285"/>
                  <geom name="r_toe_in" class="foot_contact" pos="0.055 0.020 -0.0285"/>
                  <geom name="r_heel_out" class="foot_contact" pos="-0.035 -0.036 -0.0285"/>
                  <geom name="r_heel_in" class="foot_contact" pos="-0.035 0.020 -0.0285"/>
                  <site name="r_sole" type="box" size="0.06 0.04 0.012" pos="0.01 -0.008 -0.0335"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- One ground plane per foot sphere, placed by the simulation (see the header). -->
    <body name="ground_l_toe_out" mocap="true"><geom name="ground_l_toe_out" class="ground"/></body>
    <body name="ground_l_toe_in" mocap="true"><geom name="ground_l_toe_in" class="ground"/></body>
    <body name="ground_l_heel_out" mocap="true"><geom name="ground_l_heel_out" class="ground"/></body>
    <body name="ground_l_heel_in" mocap="true"><geom name="ground_l_heel_in" class="ground"/></body>
    <body name="ground_r_toe_out" mocap="true"><geom name="ground_r_toe_out" class="ground"/></body>
    <body name="ground_r_toe_in" mocap="true"><geom name="ground_r_toe_in" class="ground"/></body>
    <body name="ground_r_heel_out" mocap="true"><geom name="ground_r_heel_out" class="ground"/></body>
    <body name="ground_r_heel_in" mocap="true"><geom name="ground_r_heel_in" class="ground"/></body>
  </worldbody>

  <contact>
    <pair geom1="l_toe_out" geom2="ground_l_toe_out"/>
    <pair geom1="l_toe_in" geom2="ground_l_toe_in"/>
    <pair geom1="l_heel_out" geom2="ground_l_heel_out"/>
    <pair geom1="l_heel_in" geom2="ground_l_heel_in"/>
    <pair geom1="r_toe_out" geom2="ground_r_toe_out"/>
    <pair geom1="r_toe_in" geom2="ground_r_toe_in"/>
    <pair geom1="r_heel_out" geom2="ground_r_heel_out"/>
    <pair geom1="r_heel_in" geom2="ground_r_heel_in"/>
    <!-- leg against leg (see the header): every left segment against every right one -->
    <pair class="leg_leg" geom1="l_thigh" geom2="r_thigh"/>
    <pair class="leg_leg" geom1="l_thigh" geom2="r_shank"/>
    <pair class="leg_leg" geom1="l_shank" geom2="r_thigh"/>
    <pair class="leg_leg" geom1="l_shank" geom2="r_shank"/>
    <pair class="leg_leg" geom1="l_shank" geom2="r_foot"/>
    <pair class="leg_leg" geom1="r_shank" geom2="l_foot"/>
    <pair class="leg_leg" geom1="l_foot" geom2="r_foot"/>
  </contact>

  <actuator>
    <position name="head_pan" joint="head_pan"/>
    <position name="head_tilt" joint="head_tilt"/>
    <position name="l_shoulder_pitch" joint="l_shoulder_pitch"/>
    <position name="l_shoulder_roll" joint="l_shoulder_roll"/>
    <position name="l_elbow" joint="l_elbow"/>
    <position name="r_shoulder_pitch" joint="r_shoulder_pitch"/>
    <position name="r_shoulder_roll" joint="r_shoulder_roll"/>
    <position name="r_elbow" joint="r_elbow"/>
    <position name="l_hip_yaw" joint="l_hip_yaw"/>
    <position name="l_hip_roll" joint="l_hip_roll"/>
    <position name="l_hip_pitch" joint="l_hip_pitch"/>
    <position name="l_knee" joint="l_knee"/>
    <position name="l_ankle_pitch" joint="l_ankle_pitch"/>
    <position name="l_ankle_roll" joint="l_ankle_roll"/>
    <position name="r_hip_yaw" joint="r_hip_yaw"/>
    <position name="r_hip_roll" joint="r_hip_roll"/>
    <position name="r_hip_pitch" joint="r_hip_pitch"/>
    <position name="r_knee" joint="r_knee"/>
    <position name="r_ankle_pitch" joint="r_ankle_pitch"/>
    <position name="r_ankle_roll" joint="r_ankle_roll"/>
  </actuator>

  <custom>
    <!-- the MX-28's no-load speed [W], read by mjxgp.sim.model for the plausibility figures -->
    <numeric name="servo_no_load_speed" data="12.26"/>
  </custom>

  <sensor>
    <accelerometer name="accel" site="imu"/>
    <gyro name="gyro" site="imu"/>
    <touch name="l_touch" site="l_sole"/>
    <touch name="r_touch" site="r_sole"/>
  </sensor>
</mujoco>
