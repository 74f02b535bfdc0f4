<!-- HMEpp env/assets/point.xml, textures dropped (they do not affect physics). The actuators are the original's
     "dummy actuators for providing ranges": ctrl is never written. hme.envs.maze_physics adds one box per
     wall square with MjSpec. -->
<mujoco model="point_maze">
  <compiler inertiafromgeom="true" angle="degree" coordinate="local"/>
  <option timestep="0.02" integrator="RK4"/>
  <default>
    <joint limited="false" armature="0" damping="0"/>
    <geom condim="3" conaffinity="0" margin="0" friction="1.0 0.5 0.5" rgba="0.8 0.6 0.4 1" density="100"/>
  </default>
  <worldbody>
    <light directional="true" cutoff="100" exponent="1" diffuse="1 1 1" specular=".1 .1 .1" pos="0 0 1.3"
           dir="-0 0 -1.3"/>
    <geom name="floor" pos="0 0 0" size="40 40 40" type="plane" conaffinity="1" rgba="0.8 0.9 0.8 1"
          condim="3"/>
    <body name="torso" pos="0 0 0">
      <geom name="pointbody" type="sphere" size="0.5" pos="0 0 0.5" rgba="0.8 0.4 0.1 1"
            solimp="0.9 0.99 0.001"/>
      <geom name="pointarrow" type="box" size="0.5 0.1 0.1" pos="0.6 0 0.5" rgba="0.8 0.4 0.1 1"
            solimp="0.9 0.99 0.001"/>
      <joint name="ballx" type="slide" axis="1 0 0" pos="0 0 0"/>
      <joint name="bally" type="slide" axis="0 1 0" pos="0 0 0"/>
      <joint name="rot" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
    </body>
    <site name="goal_site0" pos="1.0 0.0 0.0" rgba="0.7 0.1 0.1 1" size="0.4"/>
  </worldbody>
  <actuator>
    <motor joint="ballx" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="rot" ctrlrange="-0.25 0.25" ctrllimited="true"/>
  </actuator>
</mujoco>
