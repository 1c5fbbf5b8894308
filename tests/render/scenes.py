"""Small MJCF scenes shared by the render tests."""

PRIMITIVES_XML = """
<mujoco model="primitives">
  <visual><map znear="0.001"/></visual>
  <asset>
    <material name="grey" rgba="0.6 0.6 0.6 1"/>
    <material name="red" rgba="0.9 0.1 0.1 1" specular="0.2" shininess="0.3"/>
    <mesh name="prism" vertex="0 0 0  .08 0 0  0 .08 0  0 0 .06  .08 0 .06  0 .08 .06"/>
  </asset>
  <worldbody>
    <light name="spot" pos="0.3 -0.4 1.5" dir="-0.2 0.25 -1" diffuse="0.6 0.6 0.6" ambient="0.1 0.1 0.1"/>
    <light name="sun" directional="true" pos="0 0 2" dir="0.3 0.2 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="front" pos="0 -0.9 0.55" xyaxes="1 0 0 0 0.55 0.835"/>
    <camera name="side" pos="0.8 0.2 0.4" xyaxes="-0.25 0.97 0 -0.4 -0.1 0.9" fovy="60"/>
    <geom name="floor" type="plane" size="0.6 0.5 0.05" material="grey"/>
    <body name="b_sphere" pos="-0.3 0 0.08"><joint type="free"/>
      <geom name="sphere" type="sphere" size="0.07" material="red"/></body>
    <body name="b_capsule" pos="-0.12 0.1 0.1" euler="30 60 0"><joint type="free"/>
      <geom name="capsule" type="capsule" size="0.04 0.07" rgba="0.1 0.8 0.2 1"/></body>
    <body name="b_ellipsoid" pos="0.08 -0.05 0.09" euler="10 -20 40"><joint type="free"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.09 0.05 0.04" rgba="0.2 0.3 0.9 1"/></body>
    <body name="b_cylinder" pos="0.28 0.12 0.1" euler="70 20 10"><joint type="free"/>
      <geom name="cylinder" type="cylinder" size="0.05 0.07" rgba="0.9 0.8 0.1 1"/></body>
    <body name="b_box" pos="0.25 -0.18 0.06" euler="0 15 35"><joint type="free"/>
      <geom name="box" type="box" size="0.06 0.04 0.05" rgba="0.7 0.2 0.8 1"/></body>
    <body name="b_mesh" pos="-0.1 -0.2 0.05" euler="20 0 50"><joint type="free"/>
      <geom name="prism" type="mesh" mesh="prism" rgba="0.2 0.8 0.8 1"/></body>
    <geom name="hidden" type="sphere" size="0.05" pos="0 0.3 0.05" group="3"/>
    <geom name="clear" type="box" size="0.05 0.05 0.05" pos="0.1 0.3 0.05" rgba="1 1 1 0"/>
  </worldbody>
</mujoco>
"""
