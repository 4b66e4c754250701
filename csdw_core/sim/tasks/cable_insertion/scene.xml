<!--
  Cable insertion: a fixed socket (a square hole with a back wall, mouth at the body
  origin, +x = insertion direction) with an insertion carriage, and a free cable plug
  (+x is the plug axis, tip at +x). Merged into csdw_core/sim/arena.xml; the hand welds
  of the graspables are added by the scene loader. task.py applies the SimConfig knobs
  (clearance, seat depth, friction, detent) after loading; values here are the defaults.

  Carriage: a body on a slide joint along the socket axis with joint friction, damping
  and a hard stop at the seat. On engagement the weld socket_engage ties the plug to the
  carriage (prismatic engagement). The position actuator socket_detent with force range
  [-F, 0] is the latch detent: it resists with at most F past the detent point.
-->
<mujoco model="csdw_cable_insertion">
  <worldbody>
    <body name="socket" pos="0.17 0.1 0.06">
      <geom name="socket_top" type="box" pos="0.011 0 0.023" size="0.011 0.031 0.008" contype="1" conaffinity="2" rgba="0.5 0.5 0.55 1"/>
      <geom name="socket_bot" type="box" pos="0.011 0 -0.023" size="0.011 0.031 0.008" contype="1" conaffinity="2" rgba="0.5 0.5 0.55 1"/>
      <geom name="socket_l" type="box" pos="0.011 0.023 0" size="0.011 0.008 0.015" contype="1" conaffinity="2" rgba="0.5 0.5 0.55 1"/>
      <geom name="socket_r" type="box" pos="0.011 -0.023 0" size="0.011 0.008 0.015" contype="1" conaffinity="2" rgba="0.5 0.5 0.55 1"/>
      <geom name="socket_back" type="box" pos="0.03 0 0" size="0.008 0.031 0.031" contype="1" conaffinity="2" rgba="0.5 0.5 0.55 1"/>
      <!-- the stand (first unnamed geom of the socket), from the socket's bottom to the table -->
      <geom type="box" pos="0.011 0 -0.0455" size="0.019 0.02 0.0145" contype="0" conaffinity="0" rgba="0.4 0.4 0.45 1"/>
      <site name="socket_mouth" pos="0 0 0" size="0.003"/>
      <body name="socket_carriage" pos="0 0 0" euler="0 0 0">
        <joint name="socket_slide" type="slide" axis="1 0 0" range="-0.01 0.018" frictionloss="1.5" damping="5" armature="0.3" solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
        <geom type="sphere" size="0.003" contype="0" conaffinity="0" mass="0.05" rgba="0 1 0 0.3"/>
      </body>
    </body>
    <body name="plug" pos="-0.2 0.1 0.012">
      <freejoint name="plug"/>
      <geom name="plug" type="box" size="0.05 0.012 0.012" mass="0.04" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.9 0.8 0.1 1"/>
      <geom type="box" pos="0.046 0 0" size="0.004 0.0072 0.0072" contype="0" conaffinity="0" mass="0.001" rgba="0.8 0.6 0.1 1"/>
      <geom type="capsule" fromto="-0.05 0 0 -0.13 0 0" size="0.005" contype="0" conaffinity="0" mass="0.001" rgba="0.1 0.1 0.1 1"/>
      <site name="plug_tip" pos="0.05 0 0" size="0.003"/>
      <site name="plug_grasp_left" pos="-0.03 0 0" size="0.003"/>
      <site name="plug_grasp_right" pos="0.005 0 0" size="0.003"/>
    </body>
  </worldbody>
  <equality>
    <weld name="socket_engage" body1="socket_carriage" body2="plug" active="false" solref="0.006 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    <position name="socket_detent" joint="socket_slide" kp="5000" kv="20" forcerange="-8 0" forcelimited="true" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
