# The 7-joint URDF arm (vtc_drake/models/arm7.urdf, capsule collision elements) as device and
# proxy, among three objects: when joint 1 tilts the arm (to about 0.40 rad), link 3 meets a
# shelf (a box) and the side of the tip (link 7) a ball, and a post (a cylinder) is touched by
# nothing. Gains and hand impedances are those of
# `n_joint_contact_task(model_file="arm7.urdf", impedances="inertia")` (each joint's scaled by
# its inertia, eq (2) holding joint by joint), rounded.
#
# The holds are rests with frictionless contacts: the arm is pinched about joint 0 and stays
# straight. The shelf is turned 3 degrees about z, so its edge pushes link 3 back and a little
# towards +y (turning joint 0 one way); the ball stands beside the tip on the +y side and
# pushes it back towards -y (the other way). The two contact normals span joints 0 and 1, the
# hand's push (joint 1 alone) is along them, and joint 0 needs no hand torque. (An untilted
# shelf and a ball ahead of the tip, normals in the arm's plane, left joint 0 free: the shelf's
# edge and the ball's curvature made it a negative spring, and VC's holds were unstable.) The
# ball is placed where link 7's axis passes at the holds' tilt (0.3973 rad, mid-way between
# the four holds': two force levels, two couplings), so its force crosses the arm's axis and
# loads no wrist joint: a sideways force on a bent wrist would turn its near-free axial
# joints. The ball is soft (500 N/m: joint 0 is held at about 95 N m/rad, and a linear check
# from a small kick still sees it move) and damped (Hunt-Crossley 30 s/m: joint 0 rings on it
# otherwise). The holds are long: the loop's slowest mode at a hold decays at 1.4-1.6/s (the
# transparent coupling's device joint 0 the slowest), and each hold ends with every joint of
# device and proxy below 1e-3 rad/s with either coupling.
name: cluttered-7dof
duration: 11.0
device:
  arm: {model_file: arm7.urdf}
  damping: [0.15, 68.0458, 0.0525250, 9.35573, 0.0134525, 0.362490, 0.000787943]
  torque_limit: [.inf, .inf, .inf, .inf, .inf, .inf, .inf]
  q0: [0, 0, 0, 0, 0, 0, 0]
  v0: [0, 0, 0, 0, 0, 0, 0]
proxy:
  arm: {model_file: arm7.urdf}
  q0: [0, 0, 0, 0, 0, 0, 0]
  v0: [0, 0, 0, 0, 0, 0, 0]
coupling: !VirtualCoupling
  B_vc: [0.05, 22.6819, 0.0175083, 3.11858, 0.00448417, 0.120830, 0.000262648]
  K_vc: [2.0, 907.278, 0.700334, 124.743, 0.179367, 4.83321, 0.0105059]
  b_v: [0.05, 22.6819, 0.0175083, 3.11858, 0.00448417, 0.120830, 0.000262648]
# the observer's gain Y = c I sets its bandwidth L = Y M⁻¹: the paper's c = 0.035 suits the
# Omni's ~1e-4 kg m² joints but makes this arm's shoulder (~0.5 kg m²) observe in seconds; with
# c = 3.5 the heavy joints observe at a few rad/s and the wrist faster (the sampled observer
# is the exact zero-order-hold discretisation: stable for any gain)
observer: {c: 3.5}
objects:
  - !Box
    name: shelf
    size: [0.1, 0.3, 0.1]
    # its near top edge meets link 3 at a tilt of 0.39 rad
    pose: {translation: [0.2471, 0.0, 0.65], rotation: !Rpy {deg: [0.0, 0.0, -3.0]}}
    point_contact_stiffness: 5000.0
    onset: {enabled: true, pulse_gain: 0.0, pulse_duration: 0.0}
  - !Sphere
    name: ball
    radius: 0.1
    # beside link 7 (radius 0.015), 1.13 m up the arm from joint 1, at a tilt of 0.3973 rad
    pose: {translation: [0.4372, 0.115, 1.3420]}
    point_contact_stiffness: 500.0
    hunt_crossley_dissipation: 30.0
    onset: {enabled: true, pulse_gain: 0.0, pulse_duration: 0.0}
  - !Cylinder
    name: post
    radius: 0.05
    length: 1.0
    pose: {translation: [-0.3, 0.3, 0.5]}
    point_contact_stiffness: 5000.0
    onset: {enabled: true, pulse_gain: 0.0, pulse_duration: 0.0}
human: !ImpedanceHand
  stiffness: [5.0, 453.639, 0.350167, 62.3715, 0.0896835, 2.41660, 0.00525295]
  damping: [0.5, 136.092, 0.105050, 18.7115, 0.0269050, 0.724981, 0.00157589]
  # [t, q_0 .. q_6]: tilt the arm (joint 1) onto the shelf and the ball (contact at ~2.3 s),
  # hold at two force levels (1.2-6.3 s, 6.7-9.7 s), release
  waypoints:
    - [0.0, 0, 0.0, 0, 0, 0, 0, 0]
    - [0.3, 0, 0.0, 0, 0, 0, 0, 0]
    - [1.2, 0, 0.41, 0, 0, 0, 0, 0]
    - [6.3, 0, 0.41, 0, 0, 0, 0, 0]
    - [6.7, 0, 0.42, 0, 0, 0, 0, 0]
    - [9.7, 0, 0.42, 0, 0, 0, 0, 0]
    - [10.7, 0, 0.0, 0, 0, 0, 0, 0]
