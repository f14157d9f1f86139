"""Two MJCF models that ship with jilqr: twins of the hand-written cart-pole and acrobot."""

CARTPOLE_XML = """
<mujoco model="cartpole">
  <option timestep="0.025" integrator="Euler" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0"/>
      <geom type="box" size="0.1 0.05 0.05" mass="1" contype="0" conaffinity="0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.02" mass="0.1" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="slider" gear="1"/></actuator>
</mujoco>
"""
"""An example MJCF: the twin of `jilqr.systems.cartpole` (cart 1 kg, a 1 m pole of 0.1 kg
hanging at theta = 0, a force on the cart, no friction, no contacts). With
``jilqr.mujoco.load(CARTPOLE_XML, substeps=2)`` a stage is 0.05 s, the hand-written model's step.

Not an exact twin: its hinge angle is the negative of the hand-written theta (the hinge
turns about +y), its capsule pole has 0.00880 kg m^2 about the centre of mass against the
rod's 0.00833, and g is 9.81 against 9.8. jilqr's cart-pole costs, even in theta, apply
unchanged. tests/test_mujoco.py checks MuJoCo's accelerations against the hand-written
equations with MuJoCo's numbers and the sign."""

ACROBOT_XML = """
<mujoco model="acrobot">
  <option timestep="0.005" integrator="Euler" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link1">
      <joint name="shoulder" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 -0.4" mass="1" diaginertia="0.7 0.7 0.7"/>
      <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.03" mass="0" contype="0" conaffinity="0"/>
      <body name="link2" pos="0 0 -1">
        <joint name="elbow" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.5" mass="0.5" diaginertia="0.3 0.3 0.3"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="0" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="elbow" gear="1"/></actuator>
</mujoco>
"""
"""An example MJCF: the paper's acrobot (`jilqr.systems.acrobot`, Table 1) with explicit
inertials: link 1 of 1 kg, 0.7 kg m^2 about its centre of mass 0.4 m below the shoulder,
link 2 of 0.5 kg, 0.3 kg m^2, 0.5 m below the elbow, l1 = 1 m, g = 9.81, the torque at the
elbow, angles from hanging down with the hand-written signs (x = (q1, q2, dq1, dq2)). Its
accelerations equal eq. 12 to rounding (tests/test_mujoco.py). The integrators differ: MuJoCo's
Euler is semi-implicit (the positions move with the new velocities), the paper's explicit,
both with dt = 0.005 s, so the optima differ slightly."""
