<!-- A toy task for the registry tests: one free cube on the table. -->
<mujoco model="csdw_toy_lift">
  <worldbody>
    <body name="cube" pos="-0.15 0.05 0.015">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.015 0.015 0.015" mass="0.03" contype="2" conaffinity="7" friction="1 0.01 0.001" rgba="0.2 0.6 0.9 1"/>
      <site name="cube_grasp_left" pos="0 0 0" size="0.003"/>
      <site name="cube_grasp_right" pos="0 0 0" size="0.003"/>
    </body>
  </worldbody>
</mujoco>
