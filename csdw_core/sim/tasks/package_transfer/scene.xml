<!--
  Package transfer: a fixed tray on the table and a soft package of three boxes (pkg_0,
  pkg_1, pkg_2) joined by two compliant hinges each (bend about y, twist about x). Merged
  into csdw_core/sim/arena.xml; the hand welds of the graspables are added by the scene
  loader. task.py applies the SimConfig knobs (segment size and mass, hinge stiffness and
  damping, friction) after loading; values here are the defaults.
-->
<mujoco model="csdw_package_transfer">
  <worldbody>
    <body name="tray" pos="0.2 0.12 0">
      <geom name="tray_floor" type="box" pos="0 0 0.0025" size="0.126 0.106 0.0025" contype="1" conaffinity="2" rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w1" type="box" pos="0.123 0 0.02" size="0.003 0.106 0.02" contype="1" conaffinity="2" rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w2" type="box" pos="-0.123 0 0.02" size="0.003 0.106 0.02" contype="1" conaffinity="2" rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w3" type="box" pos="0 0.103 0.02" size="0.126 0.003 0.02" contype="1" conaffinity="2" rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w4" type="box" pos="0 -0.103 0.02" size="0.126 0.003 0.02" contype="1" conaffinity="2" rgba="0.6 0.5 0.4 1"/>
    </body>
    <body name="pkg_0" pos="-0.2 0.05 0.015">
      <freejoint name="pkg_0"/>
      <geom name="pkg_0" type="box" size="0.025 0.02 0.015" mass="0.05" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.75 0.6 0.4 1"/>
      <site name="pkg_0_grasp_left" pos="0 0 0" size="0.003"/>
      <site name="pkg_0_grasp_right" pos="0 0 0" size="0.003"/>
      <body name="pkg_1" pos="0.054 0 0">
        <joint name="pkg_bend_1" axis="0 1 0" type="hinge" pos="-0.027 0 0" stiffness="0.5" damping="0.02" range="-1.2 1.2" armature="0.0005"/>
        <joint name="pkg_twist_1" axis="1 0 0" type="hinge" pos="-0.027 0 0" stiffness="0.5" damping="0.02" range="-1.2 1.2" armature="0.0005"/>
        <geom name="pkg_1" type="box" size="0.025 0.02 0.015" mass="0.05" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.75 0.6 0.4 1"/>
        <site name="pkg_1_grasp_left" pos="0 0 0" size="0.003"/>
        <site name="pkg_1_grasp_right" pos="0 0 0" size="0.003"/>
        <body name="pkg_2" pos="0.054 0 0">
          <joint name="pkg_bend_2" axis="0 1 0" type="hinge" pos="-0.027 0 0" stiffness="0.5" damping="0.02" range="-1.2 1.2" armature="0.0005"/>
          <joint name="pkg_twist_2" axis="1 0 0" type="hinge" pos="-0.027 0 0" stiffness="0.5" damping="0.02" range="-1.2 1.2" armature="0.0005"/>
          <geom name="pkg_2" type="box" size="0.025 0.02 0.015" mass="0.05" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.75 0.6 0.4 1"/>
          <site name="pkg_2_grasp_left" pos="0 0 0" size="0.003"/>
          <site name="pkg_2_grasp_right" pos="0 0 0" size="0.003"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
