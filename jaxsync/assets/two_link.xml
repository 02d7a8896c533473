<!--
  The two-link planar manipulator of Slotine & Li, "Applied Nonlinear Control" (Prentice
  Hall, 1991), Sec. 9.2 (p. 396), parameter for parameter the twin of
  jaxsync/robots/two_link.py (TwoLinkArm):
    m1 = 1 kg, l1 = 1 m, lc1 = 0.5 m, I1 = 0.12 kg m^2   (link 1)
    me = 2 kg, lce = 0.6 m, delta_e = 30 deg, Ie = 0.25 kg m^2   (link 2 + load, the "end effector")
  The end effector's centre of mass sits at distance lce from joint 2, at angle -delta_e
  from the link-2 axis, so that M12 = a2 + a3 cos q2 + a4 sin q2 with
  a3 = me l1 lce cos(delta_e), a4 = me l1 lce sin(delta_e), as in the book:
    lce cos(30 deg) = 0.5196152422706632, lce sin(30 deg) = 0.3.
  The arm moves in the horizontal plane: joints turn about the vertical z axis, so gravity
  (along -z) exerts no joint torque (g(q) = 0, as in the closed form).  Only the inertia
  about z (I1, Ie) enters the planar dynamics; the x/y moments are set equal to it so the
  tensor is physical.  No contacts, no limits, no damping: the robot contract's
  M(q) q'' + C(q, q') q' + g(q) = tau exactly.
-->
<mujoco model="two_link_slotine_li">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0 0 -9.81" timestep="0.005">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="link1" pos="0 0 0">
      <joint name="q1" type="hinge" axis="0 0 1" pos="0 0 0"/>
      <inertial pos="0.5 0 0" mass="1.0" diaginertia="0.12 0.12 0.12"/>
      <geom type="capsule" fromto="0 0 0 1 0 0" size="0.04" contype="0" conaffinity="0"/>
      <body name="link2" pos="1.0 0 0">
        <joint name="q2" type="hinge" axis="0 0 1" pos="0 0 0"/>
        <inertial pos="0.5196152422706632 -0.3 0" mass="2.0" diaginertia="0.25 0.25 0.25"/>
        <geom type="capsule" fromto="0 0 0 0.5196152422706632 -0.3 0" size="0.04" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau1" joint="q1" gear="1"/>
    <motor name="tau2" joint="q2" gear="1"/>
  </actuator>
</mujoco>
