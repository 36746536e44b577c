<!--
  AzureLoong (OpenLoong "Qinglong") full-size humanoid, MJX-friendly derivative.
  Copyright (C) 2024 Humanoid Robot (Shanghai) Co., Ltd. Licensed under the Apache License 2.0 (LICENSE).
  Derived from loongOpen/openloong-dyn-control models/AzureLoong.xml (commit 9f772a1) by
  derive_mjcf.py; modified: primitive geoms instead of meshes, feet-floor contact pairs only, MJX
  options, leg torque motors, reflected armature. See CHANGES.md.
-->
<mujoco model="azureloong">
  <compiler angle="radian" autolimits="true" />
  <option timestep="0.004" iterations="4" ls_iterations="6" solver="Newton" cone="pyramidal" jacobian="dense" gravity="0 0 -9.81">
    <flag eulerdamp="disable" />
  </option>
  <default>
    <joint damping="0.1" frictionloss="2" armature="0.01" />
    <geom contype="0" conaffinity="0" density="0" />
    <default class="visual">
      <geom group="1" material="limb" />
    </default>
    <default class="foot">
      <geom type="box" group="1" material="foot" />
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.22 0.25 0.3" rgb2="0.32 0.35 0.4" width="512" height="512" />
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.85" rgb2="0.1 0.12 0.15" width="256" height="256" />
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1" />
    <material name="body" rgba="0.85 0.86 0.88 1" />
    <material name="limb" rgba="0.25 0.45 0.8 1" />
    <material name="head" rgba="0.15 0.15 0.18 1" />
    <material name="foot" rgba="0.9 0.35 0.2 1" />
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" group="0" />
    <body name="base_link" pos="0 0 1.1" euler="0 0 0">
      <freejoint name="float_base" />
      <inertial pos="-0.0056641 -0.0013367 0.23829" mass="22.447" fullinertia="0.3742 0.27691 0.22104 0 0 0" />
      <site name="imu" quat="1 0 0 0" />
      <body name="Link_head_yaw" pos="0.009 0 0.4064">
        <inertial pos="4.6974e-12 -0.0020814 0.044801" quat="0.706933 0.0156756 -0.0156771 0.706933" mass="0.84249" diaginertia="0.000700588 0.000629 0.000553812" />
        <joint name="J_head_yaw" pos="0 0 0" axis="0 0 1" limited="true" range="-1.5708 1.5708" armature="0.000052" />
        <body name="Link_head_pitch" pos="0 -0.0346 0.0485">
          <inertial pos="0.020569 0.033004 0.125" quat="0.971231 0.0144748 -0.227812 -0.0678373" mass="1.3943" diaginertia="0.00638305 0.0062882 0.00448155" />
          <joint name="J_head_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.7854 0.7854" armature="0.000052" />
          <geom type="sphere" pos="0.02 0.0346 0.12" size="0.095" material="head" class="visual" />
        </body>
        <geom type="capsule" fromto="0 0 0 0 -0.0346 0.0485" size="0.03" class="visual" />
      </body>
      <body name="Link_arm_r_01" pos="0.004 -0.1616 0.3922">
        <inertial pos="0.0044946 -0.038294 -1.8744e-06" quat="0.000163626 0.707114 -0.000812324 0.707099" mass="0.75641" diaginertia="0.00084299 0.00080305 0.00058712" />
        <joint name="J_arm_r_01" pos="0 0 0" axis="0 -1 0" limited="true" range="-2.96706 2.96706" />
        <body name="Link_arm_r_02" pos="-0.042 -0.041 0">
          <inertial pos="0.042 -0.0674307 0" quat="0.5 0.5 -0.5 0.5" mass="0.985" diaginertia="0.00226269 0.00173099 0.00115402" />
          <joint name="J_arm_r_02" pos="0 0 0" axis="-1 0 0" limited="true" range="-1.8326 1.8326" />
          <body name="Link_arm_r_03" pos="0.042 -0.1226 0">
            <inertial pos="-0.00141358 -0.164663 0.0207579" quat="0.393686 0.486665 -0.599783 0.498426" mass="0.959" diaginertia="0.00210317 0.0020627 0.000754856" />
            <joint name="J_arm_r_03" pos="0 0 0" axis="0 -1 0" limited="true" range="-2.96706 2.96706" />
            <body name="Link_arm_r_04" pos="0.0353 -0.1774 0.024">
              <inertial pos="-0.038727 -0.060767 -0.021003" quat="0.604239 0.33822 -0.521179 0.498874" mass="0.6" diaginertia="0.00109317 0.000708459 0.0006485" />
              <joint name="J_arm_r_04" pos="0 0 0" axis="-1 0 0" limited="true" range="0 2.96706" />
              <body name="Link_arm_r_05" pos="-0.0353 -0.1035 -0.024">
                <inertial pos="3.2712e-05 -0.068658 -0.00011178" quat="0.706544 0.70766 0.00261085 -0.00247088" mass="0.68976" diaginertia="0.00252251 0.0024111 0.000448695" />
                <joint name="J_arm_r_05" pos="0 0 0" axis="0 -1 0" limited="true" range="-2.96706 2.96706" />
                <body name="Link_arm_r_06" pos="-0.0265 -0.1965 0">
                  <inertial pos="0.026078 -8.9588e-07 0.0016637" quat="0.707129 -0.001851 -0.00188388 0.70708" mass="0.28" diaginertia="0.00015693 0.000145601 0.000104979" />
                  <joint name="J_arm_r_06" pos="0 0 0" axis="1 0 0" limited="true" range="-1.8326 1.8326" />
                  <body name="Link_arm_r_07" pos="0.0265 0 0.0318">
                    <inertial pos="-0.007859 -0.15817 -0.027736" quat="0.564353 0.549047 -0.441272 0.430501" mass="0.61354" diaginertia="0.00303733 0.00257126 0.000729309" />
                    <joint name="J_arm_r_07" pos="0 0 0" axis="0 0 1" limited="true" range="-1.0472 1.0472" />
                    <geom type="capsule" fromto="0 0 0 -0.015718 -0.31634 -0.055472" size="0.035" class="visual" />
                  </body>
                  <geom type="capsule" fromto="0 0 0 0.0265 0 0.0318" size="0.04" class="visual" />
                </body>
                <geom type="capsule" fromto="0 0 0 -0.0265 -0.1965 0" size="0.04" class="visual" />
              </body>
              <geom type="capsule" fromto="0 0 0 -0.0353 -0.1035 -0.024" size="0.04" class="visual" />
            </body>
            <geom type="capsule" fromto="0 0 0 0.0353 -0.1774 0.024" size="0.04" class="visual" />
          </body>
          <geom type="capsule" fromto="0 0 0 0.042 -0.1226 0" size="0.04" class="visual" />
        </body>
        <geom type="capsule" fromto="0 0 0 -0.042 -0.041 0" size="0.04" class="visual" />
      </body>
      <body name="Link_arm_l_01" pos="0.004 0.1616 0.3922">
        <inertial pos="-0.00449465 0.0382942 -1.8744e-06" quat="0.000812357 0.707099 -0.000163548 0.707114" mass="0.756406" diaginertia="0.000842986 0.000803053 0.000587115" />
        <joint name="J_arm_l_01" pos="0 0 0" axis="0 1 0" limited="true" range="-2.96706 2.96706" />
        <body name="Link_arm_l_02" pos="0.042 0.041 0">
          <inertial pos="-0.042 0.0674307 0" quat="0.5 0.5 -0.5 0.5" mass="0.985" diaginertia="0.00226269 0.00173099 0.00115402" />
          <joint name="J_arm_l_02" pos="0 0 0" axis="1 0 0" limited="true" range="-1.8326 1.8326" />
          <body name="Link_arm_l_03" pos="-0.042 0.1226 0">
            <inertial pos="0.00141358 0.164663 0.0207579" quat="0.599783 0.498426 -0.393686 0.486665" mass="0.959" diaginertia="0.00210317 0.0020627 0.000754856" />
            <joint name="J_arm_l_03" pos="0 0 0" axis="0 1 0" limited="true" range="-2.96706 2.96706" />
            <body name="Link_arm_l_04" pos="-0.0353 0.1774 0.024">
              <inertial pos="0.038727 0.0607672 -0.0210032" quat="0.521173 0.498883 -0.604241 0.338212" mass="0.6" diaginertia="0.00109314 0.000708454 0.000648497" />
              <joint name="J_arm_l_04" pos="0 0 0" axis="1 0 0" limited="true" range="0 2.96706" />
              <body name="Link_arm_l_05" pos="0.0353 0.1035 -0.024">
                <inertial pos="-3.2712e-05 0.068658 -0.00011178" quat="0.70766 0.706544 -0.00247088 0.00261085" mass="0.68976" diaginertia="0.00252251 0.0024111 0.000448695" />
                <joint name="J_arm_l_05" pos="0 0 0" axis="0 1 0" limited="true" range="-2.96706 2.96706" />
                <body name="Link_arm_l_06" pos="0.0265 0.1965 0">
                  <inertial pos="-0.0260777 8.95877e-07 0.00166373" quat="0.707129 0.00185121 0.00188409 0.70708" mass="0.28" diaginertia="0.000156927 0.000145598 0.000104981" />
                  <joint name="J_arm_l_06" pos="0 0 0" axis="-1 0 0" limited="true" range="-1.8326 1.8326" />
                  <body name="Link_arm_l_07" pos="-0.0265 0 0.0318">
                    <inertial pos="-0.0077872 0.15705 -0.027733" quat="0.549022 0.564357 -0.430499 0.441302" mass="0.61354" diaginertia="0.00303693 0.00257077 0.000729304" />
                    <joint name="J_arm_l_07" pos="0 0 0" axis="0 0 1" limited="true" range="-1.0472 1.0472" />
                    <geom type="capsule" fromto="0 0 0 -0.0155744 0.3141 -0.055466" size="0.035" class="visual" />
                  </body>
                  <geom type="capsule" fromto="0 0 0 -0.0265 0 0.0318" size="0.04" class="visual" />
                </body>
                <geom type="capsule" fromto="0 0 0 0.0265 0.1965 0" size="0.04" class="visual" />
              </body>
              <geom type="capsule" fromto="0 0 0 0.0353 0.1035 -0.024" size="0.04" class="visual" />
            </body>
            <geom type="capsule" fromto="0 0 0 -0.0353 0.1774 0.024" size="0.04" class="visual" />
          </body>
          <geom type="capsule" fromto="0 0 0 -0.042 0.1226 0" size="0.04" class="visual" />
        </body>
        <geom type="capsule" fromto="0 0 0 0.042 0.041 0" size="0.04" class="visual" />
      </body>
      <body name="Link_waist_pitch" pos="0 -0.0655 0">
        <inertial pos="-0.00073496 0.049925 -2.9695e-05" quat="0.474566 0.52397 -0.47697 0.522247" mass="2.6964" diaginertia="0.00619063 0.00520125 0.00473712" />
        <joint name="J_waist_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.29671 0.7854" armature="0.00008" />
        <body name="Link_waist_roll" pos="-0.064 0.0655 0">
          <inertial pos="-0.0037424 -0.001 -0.016856" quat="0.40875 0.576995 0.576995 0.40875" mass="2.9806" diaginertia="0.018825 0.0173147 0.00587397" />
          <joint name="J_waist_roll" pos="0 0 0" axis="1 0 0" limited="true" range="-0.69813 0.69813" armature="0.00008" />
          <body name="Link_waist_yaw" pos="0.0675 0 -0.098">
            <inertial pos="-0.096172 -0.001 -0.057836" quat="0.41575 0.41575 -0.571972 0.571972" mass="7.3588" diaginertia="0.109523 0.0897521 0.032766" />
            <joint name="J_waist_yaw" pos="0 0 0" axis="0 0 1" limited="true" range="-0.7854 0.7854" armature="0.00008" />
            <body name="Link_hip_r_roll" pos="-0.0875 -0.12 -0.069">
              <inertial pos="0.075725 -0.0010616 0.016591" quat="0.611438 0.357571 0.363289 0.605233" mass="2.4334" diaginertia="0.00450678 0.00399625 0.00360607" />
              <joint name="J_hip_r_roll" pos="0 0 0" axis="1 0 0" limited="true" range="-0.17453 0.43633" armature="0.091107" />
              <body name="Link_hip_r_yaw" pos="0.08225 0 -0.01">
                <inertial pos="-3.0911e-08 -0.0071356 -0.10063" quat="0.706536 -0.0284037 0.0284037 0.706536" mass="3.4303" diaginertia="0.0080901 0.0077365 0.0066316" />
                <joint name="J_hip_r_yaw" pos="0 0 0" axis="0 0 1" limited="true" range="-0.69813 0.69813" armature="0.028943" />
                <body name="Link_hip_r_pitch" pos="0 0.03675 -0.1055">
                  <inertial pos="0.0010856 -0.05497 -0.14535" quat="0.999574 0.0167987 -0.0132686 -0.0198624" mass="5.2378" diaginertia="0.0434867 0.0378166 0.0151377" />
                  <joint name="J_hip_r_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.7854 1.8326" armature="0.11461" />
                  <body name="Link_knee_r_pitch" pos="0 -0.01125 -0.4">
                    <inertial pos="-0.0096425 2.9338e-06 -0.13601" quat="0.646651 -0.000144685 -0.016567 0.762606" mass="2.9775" diaginertia="0.024207 0.0238608 0.00228446" />
                    <joint name="J_knee_r_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-2.35619 0.08727" armature="0.11461" />
                    <body name="Link_ankle_r_pitch" pos="0 0 -0.387">
                      <inertial pos="-6.1835e-12 -1.2655e-07 -2.4682e-08" quat="0.707107 0.707107 0 0" mass="0.10145" diaginertia="2.7175e-05 2.6565e-05 6.1118e-06" />
                      <joint name="J_ankle_r_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.47 0.87" armature="0.013173" />
                      <body name="Link_ankle_r_roll">
                        <inertial pos="0.041078 -8.9152e-08 -0.043909" quat="0 0.735951 0 0.677035" mass="0.75229" diaginertia="0.00365937 0.0036465 0.000416828" />
                        <joint name="J_ankle_r_roll" pos="0 0 0" axis="1 0 0" limited="true" range="-0.43633 0.43633" armature="0.013173" />
                        <geom name="r_foot" class="foot" pos="0.04750461363863139 8.266688098764184e-05 -0.02654531035541249" size="0.1225  0.0400  0.0435 " />
                        <geom name="r_sole0" type="sphere" size="0.01" pos="0.160005 0.0300827 -0.0600453" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="r_sole1" type="sphere" size="0.01" pos="0.160005 -0.0299173 -0.0600453" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="r_sole2" type="sphere" size="0.01" pos="-0.0649954 0.0300827 -0.0600453" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="r_sole3" type="sphere" size="0.01" pos="-0.0649954 -0.0299173 -0.0600453" group="3" rgba="0.2 0.2 0.2 1" />
                      </body>
                    </body>
                    <geom type="capsule" fromto="0 0 0 0 0 -0.387" size="0.05" class="visual" />
                  </body>
                  <geom type="capsule" fromto="0 0 0 0 -0.01125 -0.4" size="0.065" class="visual" />
                </body>
                <geom type="capsule" fromto="0 0 0 0 0.03675 -0.1055" size="0.055" class="visual" />
              </body>
              <geom type="capsule" fromto="0 0 0 0.08225 0 -0.01" size="0.055" class="visual" />
            </body>
            <body name="Link_hip_l_roll" pos="-0.0875 0.12 -0.069">
              <inertial pos="0.075725 -0.00093843 0.016591" quat="0.572176 0.411639 0.40134 0.584888" mass="2.4334" diaginertia="0.00425705 0.00397474 0.0033778" />
              <joint name="J_hip_l_roll" pos="0 0 0" axis="1 0 0" limited="true" range="-0.17453 0.43633" armature="0.091107" />
              <body name="Link_hip_l_yaw" pos="0.08225 0 -0.01">
                <inertial pos="-3.1716e-08 0.0071358 -0.10063" quat="0.706536 0.0284018 -0.0284018 0.706536" mass="3.4304" diaginertia="0.0080901 0.0077365 0.0066315" />
                <joint name="J_hip_l_yaw" pos="0 0 0" axis="0 0 1" limited="true" range="-0.69813 0.69813" armature="0.028943" />
                <body name="Link_hip_l_pitch" pos="0 -0.03675 -0.1055">
                  <inertial pos="0.0010856 0.05497 -0.14535" quat="0.999573 -0.0167988 -0.0132685 0.0198712" mass="5.2378" diaginertia="0.0434867 0.0378166 0.0151377" />
                  <joint name="J_hip_l_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.7854 1.8326" armature="0.11461" />
                  <body name="Link_knee_l_pitch" pos="0 0.01125 -0.4">
                    <inertial pos="-0.0096425 -2.8684e-06 -0.13601" quat="0.762609 -0.016566 -0.000146223 0.646648" mass="2.9775" diaginertia="0.024206 0.0238598 0.00228447" />
                    <joint name="J_knee_l_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-2.35619 0.08727" armature="0.11461" />
                    <body name="Link_ankle_l_pitch" pos="0 0 -0.387">
                      <inertial pos="-6.1835e-12 1.2655e-07 6.7022e-08" quat="0.707107 0.707107 0 0" mass="0.10145" diaginertia="2.7175e-05 2.6565e-05 6.1118e-06" />
                      <joint name="J_ankle_l_pitch" pos="0 0 0" axis="0 -1 0" limited="true" range="-0.47 0.87" armature="0.013173" />
                      <body name="Link_ankle_l_roll">
                        <inertial pos="0.041077 -2.9318e-08 -0.043909" quat="0 0.735951 0 0.677035" mass="0.752288" diaginertia="0.00365937 0.0036465 0.000416828" />
                        <joint name="J_ankle_l_roll" pos="0 0 0" axis="1 0 0" limited="true" range="-0.43633 0.43633" armature="0.013173" />
                        <geom name="l_foot" class="foot" pos="0.04749999940395355 0.0012208642475975968 -0.02722398766749333" size="0.1225 0.0402  0.0442 " />
                        <geom name="l_sole0" type="sphere" size="0.01" pos="0.16 0.0314209 -0.061424" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="l_sole1" type="sphere" size="0.01" pos="0.16 -0.0289791 -0.061424" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="l_sole2" type="sphere" size="0.01" pos="-0.065 0.0314209 -0.061424" group="3" rgba="0.2 0.2 0.2 1" />
                        <geom name="l_sole3" type="sphere" size="0.01" pos="-0.065 -0.0289791 -0.061424" group="3" rgba="0.2 0.2 0.2 1" />
                      </body>
                    </body>
                    <geom type="capsule" fromto="0 0 0 0 0 -0.387" size="0.05" class="visual" />
                  </body>
                  <geom type="capsule" fromto="0 0 0 0 0.01125 -0.4" size="0.065" class="visual" />
                </body>
                <geom type="capsule" fromto="0 0 0 0 -0.03675 -0.1055" size="0.055" class="visual" />
              </body>
              <geom type="capsule" fromto="0 0 0 0.08225 0 -0.01" size="0.055" class="visual" />
            </body>
            <geom type="box" pos="-0.096172 -0.001 -0.057836" size="0.08 0.15 0.07" material="body" class="visual" />
          </body>
          <geom type="capsule" fromto="0 0 0.05 0 0 -0.06" size="0.07" material="body" class="visual" />
        </body>
      </body>
      <camera name="track" mode="trackcom" pos="2.3 -2.3 -0.25" xyaxes="0.707 0.707 0 -0.03 0.03 1" />
      <geom type="box" pos="-0.01 0 0.25" size="0.09 0.13 0.16" material="body" class="visual" />
      <geom type="capsule" fromto="0 -0.16 0.39 0 0.16 0.39" size="0.05" material="body" class="visual" />
    </body>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true" />
  </worldbody>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" />
  </visual>
  <contact>
    <pair name="floor_l_sole0" geom1="floor" geom2="l_sole0" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_l_sole1" geom1="floor" geom2="l_sole1" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_l_sole2" geom1="floor" geom2="l_sole2" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_l_sole3" geom1="floor" geom2="l_sole3" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_r_sole0" geom1="floor" geom2="r_sole0" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_r_sole1" geom1="floor" geom2="r_sole1" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_r_sole2" geom1="floor" geom2="r_sole2" condim="3" friction="1 1 0.005 0.0001 0.0001" />
    <pair name="floor_r_sole3" geom1="floor" geom2="r_sole3" condim="3" friction="1 1 0.005 0.0001 0.0001" />
  </contact>
  <actuator>
    <motor name="M_hip_l_roll" joint="J_hip_l_roll" gear="1" ctrlrange="-320 320" />
    <motor name="M_hip_l_yaw" joint="J_hip_l_yaw" gear="1" ctrlrange="-160 160" />
    <motor name="M_hip_l_pitch" joint="J_hip_l_pitch" gear="1" ctrlrange="-396 396" />
    <motor name="M_knee_l_pitch" joint="J_knee_l_pitch" gear="1" ctrlrange="-396 396" />
    <motor name="M_ankle_l_pitch" joint="J_ankle_l_pitch" gear="1" ctrlrange="-58.5 58.5" />
    <motor name="M_ankle_l_roll" joint="J_ankle_l_roll" gear="1" ctrlrange="-58.5 58.5" />
    <motor name="M_hip_r_roll" joint="J_hip_r_roll" gear="1" ctrlrange="-320 320" />
    <motor name="M_hip_r_yaw" joint="J_hip_r_yaw" gear="1" ctrlrange="-160 160" />
    <motor name="M_hip_r_pitch" joint="J_hip_r_pitch" gear="1" ctrlrange="-396 396" />
    <motor name="M_knee_r_pitch" joint="J_knee_r_pitch" gear="1" ctrlrange="-396 396" />
    <motor name="M_ankle_r_pitch" joint="J_ankle_r_pitch" gear="1" ctrlrange="-58.5 58.5" />
    <motor name="M_ankle_r_roll" joint="J_ankle_r_roll" gear="1" ctrlrange="-58.5 58.5" />
  </actuator>
</mujoco>
