<!-- The A1 on a flat floor, for MuJoCo C (validation, benchmark baseline, rendering). -->
<mujoco model="a1_scene">
  <include file="a1.xml"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="1" condim="3"
          friction="1.0 0.005 0.0001" rgba="0.8 0.8 0.8 1"/>
  </worldbody>
</mujoco>
