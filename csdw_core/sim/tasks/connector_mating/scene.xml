<!--
  Connector mating: housing A (free; mouth on its +x face, the cavity's walls in the child
  body conn_a_mouth, rotated 180 degrees about z so that its +x is the insertion direction)
  with an insertion carriage, and male half B (free; tip on its -x face). Merged into
  csdw_core/sim/arena.xml; the hand welds of the graspables are added by the scene loader.
  task.py applies the SimConfig knobs (clearance, seat depth, friction, detent) after
  loading; values here are the defaults. Carriage and detent as in cable_insertion.
-->
<mujoco model="csdw_connector_mating">
  <worldbody>
    <body name="conn_a" pos="-0.2 -0.05 0.02">
      <freejoint name="conn_a"/>
      <geom name="conn_a_back" type="box" pos="-0.011 0 0" size="0.024 0.02 0.02" mass="0.03" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.2 0.7 0.3 1"/>
      <body name="conn_a_mouth" pos="0.035 0 0" euler="0 0 3.14159265">
        <inertial pos="0.011 0 0" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="conn_a_top" type="box" pos="0.011 0 0.0165" size="0.011 0.02 0.0035" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.5 0.5 0.55 1"/>
        <geom name="conn_a_bot" type="box" pos="0.011 0 -0.0165" size="0.011 0.02 0.0035" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.5 0.5 0.55 1"/>
        <geom name="conn_a_l" type="box" pos="0.011 0.0165 0" size="0.011 0.0035 0.013" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.5 0.5 0.55 1"/>
        <geom name="conn_a_r" type="box" pos="0.011 -0.0165 0" size="0.011 0.0035 0.013" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.5 0.5 0.55 1"/>
        <site name="conn_a_mouth" pos="0 0 0" size="0.003"/>
        <body name="conn_a_carriage" pos="0 0 0" euler="0 0 0">
          <joint name="conn_a_slide" type="slide" axis="1 0 0" range="-0.01 0.018" frictionloss="1.5" damping="5" armature="0.3" solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
          <geom type="sphere" size="0.003" contype="0" conaffinity="0" mass="0.05" rgba="0 1 0 0.3"/>
        </body>
      </body>
      <site name="conn_a_grasp_left" pos="-0.012 0 0" size="0.003"/>
      <site name="conn_a_grasp_right" pos="-0.012 0 0" size="0.003"/>
    </body>
    <body name="conn_b" pos="0.2 -0.05 0.01">
      <freejoint name="conn_b"/>
      <geom name="conn_b" type="box" size="0.045 0.01 0.01" mass="0.03" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.8 0.3 0.6 1"/>
      <site name="conn_b_tip" pos="-0.045 0 0" size="0.003"/>
      <site name="conn_b_grasp_left" pos="0.018 0 0" size="0.003"/>
      <site name="conn_b_grasp_right" pos="0.018 0 0" size="0.003"/>
    </body>
  </worldbody>
  <equality>
    <weld name="conn_a_engage" body1="conn_a_carriage" body2="conn_b" active="false" solref="0.006 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    <position name="conn_a_detent" joint="conn_a_slide" kp="5000" kv="20" forcerange="-5.5 0" forcelimited="true" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
