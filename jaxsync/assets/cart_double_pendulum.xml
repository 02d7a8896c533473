<!--
  A fully actuated cart carrying a double inverted pendulum: the MJCF twin of
  jaxsync/robots/cart_pendulum.py (CartDoublePendulum, DEFAULT parameters), parameter
  for parameter.  Those parameters are jaxsync's own choice (the paper's four-robot
  simulation defers them to Chung's thesis):
    cart   m0 = 2.0 kg                          (slide joint x along world x)
    link 1 m1 = 1.0 kg, l1 = 0.6 m, uniform rod: lc1 = 0.3 m, I1 = m1 l1^2 / 12 = 0.03 kg m^2
    link 2 m2 = 0.8 kg, l2 = 0.5 m, uniform rod: lc2 = 0.25 m, I2 = m2 l2^2 / 12 = 0.2 / 12 kg m^2
    gravity 9.81 m/s^2 along -z.
  Coordinates q = (x, theta1, theta2): theta1 is link 1's angle from the upward vertical
  (hinge about +y, so a positive angle tips the rod towards +x), theta2 is link 2's angle
  relative to link 1.  Only the moment of inertia about the hinge axis (y) enters the planar
  dynamics; the x moment equals it and the z moment is a thin rod's (small, physical).
  The cart does not rotate, so its rotational inertia never enters.  No contacts, no
  limits, no damping.
-->
<mujoco model="cart_double_pendulum">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0 0 -9.81" timestep="0.005">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="cart" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0" pos="0 0 0"/>
      <inertial pos="0 0 0" mass="2.0" diaginertia="0.01 0.01 0.01"/>
      <geom type="box" size="0.15 0.1 0.05" contype="0" conaffinity="0"/>
      <body name="link1" pos="0 0 0">
        <joint name="theta1" type="hinge" axis="0 1 0" pos="0 0 0"/>
        <inertial pos="0 0 0.3" mass="1.0" diaginertia="0.03 0.03 0.0001"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.6" size="0.02" contype="0" conaffinity="0"/>
        <body name="link2" pos="0 0 0.6">
          <joint name="theta2" type="hinge" axis="0 1 0" pos="0 0 0"/>
          <inertial pos="0 0 0.25" mass="0.8" diaginertia="0.016666666666666666 0.016666666666666666 0.0001"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="force_x" joint="x" gear="1"/>
    <motor name="tau1" joint="theta1" gear="1"/>
    <motor name="tau2" joint="theta2" gear="1"/>
  </actuator>
</mujoco>
