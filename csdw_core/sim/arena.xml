<!--
  The shared arena of every CSDW task: table, light, top camera, two 6-DoF arms with
  parallel grippers, and the arms' position actuators. csdw_core.sim.scene merges a task's
  scene.xml into it (worldbody, equality and actuator children appended in order) and
  then applies the SimConfig knobs (timestep, joint armature and gravity compensation,
  actuator gains and limits, finger travel) on the MjSpec; the values written here are
  those of the default SimConfig.

  Collision classes (contype/conaffinity bits): environment 1, objects 2, finger pads 4.
  Arm links do not collide; pads touch only objects; the environment touches only objects.
-->
<mujoco model="csdw_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00166666667" integrator="implicitfast" cone="pyramidal" impratio="1">
    <flag warmstart="enable"/>
  </option>
  <size memory="4M"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.76 0.76 0.74" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>
  <default><geom solref="0.006 1" solimp="0.9 0.95 0.001"/></default>
  <worldbody>
    <light pos="0 -0.4 1.2" dir="0 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="top" pos="0 -0.55 0.75" xyaxes="1 0 0 0 0.8 0.6" fovy="60"/>
    <geom name="table" type="plane" size="0.8 0.6 0.01" material="table" contype="1" conaffinity="2" friction="0.8 0.01 0.001"/>
    <body name="left_base" pos="-0.4 0 0" euler="0 0 0">
      <geom type="cylinder" size="0.06 0.025" pos="0 0 0.025" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <body name="left_waist_link" pos="0 0 0.05" gravcomp="1">
        <joint name="left_waist" type="hinge" axis="0 0 1" range="-2.6 2.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
        <geom type="cylinder" size="0.045 0.035" pos="0 0 0.035" contype="0" conaffinity="0" mass="0.6" rgba="0.85 0.45 0.2 1"/>
        <body name="left_shoulder_link" pos="0 0 0.07" gravcomp="1">
          <joint name="left_shoulder" type="hinge" axis="0 1 0" range="-1.6 1.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" contype="0" conaffinity="0" mass="0.8" rgba="0.85 0.45 0.2 1"/>
          <body name="left_elbow_link" pos="0 0 0.3" gravcomp="1">
            <joint name="left_elbow" type="hinge" axis="0 1 0" range="-1.6 2.2" armature="0.01" damping="0" actuatorgravcomp="true"/>
            <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.026" contype="0" conaffinity="0" mass="0.35" rgba="0.85 0.45 0.2 1"/>
            <body name="left_forearm_link" pos="0.15 0 0" gravcomp="1">
              <joint name="left_forearm_roll" type="hinge" axis="1 0 0" range="-2.6 2.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
              <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.024" contype="0" conaffinity="0" mass="0.3" rgba="0.85 0.45 0.2 1"/>
              <body name="left_wrist_link" pos="0.15 0 0" gravcomp="1">
                <joint name="left_wrist_angle" type="hinge" axis="0 1 0" range="-1.8 2.2" armature="0.01" damping="0" actuatorgravcomp="true"/>
                <geom type="capsule" fromto="0 0 0 0.06 0 0" size="0.022" contype="0" conaffinity="0" mass="0.15" rgba="0.85 0.45 0.2 1"/>
                <body name="left_hand" pos="0.06 0 0" gravcomp="1">
                  <joint name="left_wrist_rotate" type="hinge" axis="1 0 0" range="-3 3" armature="0.01" damping="0" actuatorgravcomp="true"/>
                  <geom type="box" pos="0.02 0 0" size="0.02 0.045 0.015" contype="0" conaffinity="0" mass="0.2" rgba="0.3 0.3 0.3 1"/>
                  <site name="left_grasp" pos="0.075 0 0" size="0.004" rgba="1 0 0 0.5"/>
                  <body name="left_finger_a" pos="0.065 0 0" gravcomp="1">
                    <joint name="left_finger_a" type="slide" axis="0 1 0" range="0 0.035" damping="0.5" armature="0.01" actuatorgravcomp="true"/>
                    <geom name="left_pad_a" type="box" pos="0.01 0.004 0" size="0.012 0.004 0.011" mass="0.04" contype="4" conaffinity="2" friction="1.5 0.02 0.001" rgba="0.2 0.2 0.2 1"/>
                    <geom type="box" pos="-0.03 0.008 0" size="0.03 0.003 0.008" contype="0" conaffinity="0" mass="0.02" rgba="0.3 0.3 0.3 1"/>
                  </body>
                  <body name="left_finger_b" pos="0.065 0 0" gravcomp="1">
                    <joint name="left_finger_b" type="slide" axis="0 -1 0" range="0 0.035" damping="0.5" armature="0.01" actuatorgravcomp="true"/>
                    <geom name="left_pad_b" type="box" pos="0.01 -0.004 0" size="0.012 0.004 0.011" mass="0.04" contype="4" conaffinity="2" friction="1.5 0.02 0.001" rgba="0.2 0.2 0.2 1"/>
                    <geom type="box" pos="-0.03 -0.008 0" size="0.03 0.003 0.008" contype="0" conaffinity="0" mass="0.02" rgba="0.3 0.3 0.3 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="right_base" pos="0.4 0 0" euler="0 0 3.14159265359">
      <geom type="cylinder" size="0.06 0.025" pos="0 0 0.025" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <body name="right_waist_link" pos="0 0 0.05" gravcomp="1">
        <joint name="right_waist" type="hinge" axis="0 0 1" range="-2.6 2.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
        <geom type="cylinder" size="0.045 0.035" pos="0 0 0.035" contype="0" conaffinity="0" mass="0.6" rgba="0.25 0.45 0.85 1"/>
        <body name="right_shoulder_link" pos="0 0 0.07" gravcomp="1">
          <joint name="right_shoulder" type="hinge" axis="0 1 0" range="-1.6 1.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" contype="0" conaffinity="0" mass="0.8" rgba="0.25 0.45 0.85 1"/>
          <body name="right_elbow_link" pos="0 0 0.3" gravcomp="1">
            <joint name="right_elbow" type="hinge" axis="0 1 0" range="-1.6 2.2" armature="0.01" damping="0" actuatorgravcomp="true"/>
            <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.026" contype="0" conaffinity="0" mass="0.35" rgba="0.25 0.45 0.85 1"/>
            <body name="right_forearm_link" pos="0.15 0 0" gravcomp="1">
              <joint name="right_forearm_roll" type="hinge" axis="1 0 0" range="-2.6 2.6" armature="0.01" damping="0" actuatorgravcomp="true"/>
              <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.024" contype="0" conaffinity="0" mass="0.3" rgba="0.25 0.45 0.85 1"/>
              <body name="right_wrist_link" pos="0.15 0 0" gravcomp="1">
                <joint name="right_wrist_angle" type="hinge" axis="0 1 0" range="-1.8 2.2" armature="0.01" damping="0" actuatorgravcomp="true"/>
                <geom type="capsule" fromto="0 0 0 0.06 0 0" size="0.022" contype="0" conaffinity="0" mass="0.15" rgba="0.25 0.45 0.85 1"/>
                <body name="right_hand" pos="0.06 0 0" gravcomp="1">
                  <joint name="right_wrist_rotate" type="hinge" axis="1 0 0" range="-3 3" armature="0.01" damping="0" actuatorgravcomp="true"/>
                  <geom type="box" pos="0.02 0 0" size="0.02 0.045 0.015" contype="0" conaffinity="0" mass="0.2" rgba="0.3 0.3 0.3 1"/>
                  <site name="right_grasp" pos="0.075 0 0" size="0.004" rgba="1 0 0 0.5"/>
                  <body name="right_finger_a" pos="0.065 0 0" gravcomp="1">
                    <joint name="right_finger_a" type="slide" axis="0 1 0" range="0 0.035" damping="0.5" armature="0.01" actuatorgravcomp="true"/>
                    <geom name="right_pad_a" type="box" pos="0.01 0.004 0" size="0.012 0.004 0.011" mass="0.04" contype="4" conaffinity="2" friction="1.5 0.02 0.001" rgba="0.2 0.2 0.2 1"/>
                    <geom type="box" pos="-0.03 0.008 0" size="0.03 0.003 0.008" contype="0" conaffinity="0" mass="0.02" rgba="0.3 0.3 0.3 1"/>
                  </body>
                  <body name="right_finger_b" pos="0.065 0 0" gravcomp="1">
                    <joint name="right_finger_b" type="slide" axis="0 -1 0" range="0 0.035" damping="0.5" armature="0.01" actuatorgravcomp="true"/>
                    <geom name="right_pad_b" type="box" pos="0.01 -0.004 0" size="0.012 0.004 0.011" mass="0.04" contype="4" conaffinity="2" friction="1.5 0.02 0.001" rgba="0.2 0.2 0.2 1"/>
                    <geom type="box" pos="-0.03 -0.008 0" size="0.03 0.003 0.008" contype="0" conaffinity="0" mass="0.02" rgba="0.3 0.3 0.3 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="left_waist" joint="left_waist" kp="60" kv="6" forcerange="-12 12" forcelimited="true" ctrlrange="-2.6 2.6" ctrllimited="true"/>
    <position name="left_shoulder" joint="left_shoulder" kp="90" kv="8" forcerange="-20 20" forcelimited="true" ctrlrange="-1.6 1.6" ctrllimited="true"/>
    <position name="left_elbow" joint="left_elbow" kp="70" kv="6" forcerange="-15 15" forcelimited="true" ctrlrange="-1.6 2.2" ctrllimited="true"/>
    <position name="left_forearm_roll" joint="left_forearm_roll" kp="15" kv="0.8" forcerange="-4 4" forcelimited="true" ctrlrange="-2.6 2.6" ctrllimited="true"/>
    <position name="left_wrist_angle" joint="left_wrist_angle" kp="15" kv="0.8" forcerange="-4 4" forcelimited="true" ctrlrange="-1.8 2.2" ctrllimited="true"/>
    <position name="left_wrist_rotate" joint="left_wrist_rotate" kp="8" kv="0.4" forcerange="-2 2" forcelimited="true" ctrlrange="-3 3" ctrllimited="true"/>
    <position name="left_finger_a" joint="left_finger_a" kp="300" kv="8" forcerange="-15 15" forcelimited="true" ctrlrange="0 0.035" ctrllimited="true"/>
    <position name="left_finger_b" joint="left_finger_b" kp="300" kv="8" forcerange="-15 15" forcelimited="true" ctrlrange="0 0.035" ctrllimited="true"/>
    <position name="right_waist" joint="right_waist" kp="60" kv="6" forcerange="-12 12" forcelimited="true" ctrlrange="-2.6 2.6" ctrllimited="true"/>
    <position name="right_shoulder" joint="right_shoulder" kp="90" kv="8" forcerange="-20 20" forcelimited="true" ctrlrange="-1.6 1.6" ctrllimited="true"/>
    <position name="right_elbow" joint="right_elbow" kp="70" kv="6" forcerange="-15 15" forcelimited="true" ctrlrange="-1.6 2.2" ctrllimited="true"/>
    <position name="right_forearm_roll" joint="right_forearm_roll" kp="15" kv="0.8" forcerange="-4 4" forcelimited="true" ctrlrange="-2.6 2.6" ctrllimited="true"/>
    <position name="right_wrist_angle" joint="right_wrist_angle" kp="15" kv="0.8" forcerange="-4 4" forcelimited="true" ctrlrange="-1.8 2.2" ctrllimited="true"/>
    <position name="right_wrist_rotate" joint="right_wrist_rotate" kp="8" kv="0.4" forcerange="-2 2" forcelimited="true" ctrlrange="-3 3" ctrllimited="true"/>
    <position name="right_finger_a" joint="right_finger_a" kp="300" kv="8" forcerange="-15 15" forcelimited="true" ctrlrange="0 0.035" ctrllimited="true"/>
    <position name="right_finger_b" joint="right_finger_b" kp="300" kv="8" forcerange="-15 15" forcelimited="true" ctrlrange="0 0.035" ctrllimited="true"/>
  </actuator>
</mujoco>
