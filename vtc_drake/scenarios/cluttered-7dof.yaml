# The 7-joint URDF arm (vtc_drake/models/arm7.urdf, capsule collision elements) as device and
# proxy, among three objects: when joint 1 tilts the arm, link 3 meets a shelf (a box) and
# the tip (link 7) a ball at about the same angle (0.40 rad), and a post (a cylinder) is
# touched by nothing. Gains and hand impedances are those of
# `n_joint_contact_task(model_file="arm7.urdf", impedances="inertia")` (each joint's scaled by
# its inertia, eq (2) holding joint by joint), rounded.
name: cluttered-7dof
duration: 6.0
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
    pose: {translation: [0.25, 0.0, 0.65]}
    point_contact_stiffness: 5000.0
    onset: {enabled: true, pulse_gain: 0.0, pulse_duration: 0.0}
  - !Sphere
    name: ball
    radius: 0.06
    pose: {translation: [0.5182, 0.0, 1.3512]}
    point_contact_stiffness: 5000.0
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
  # [t, q_0 .. q_6]: tilt the arm (joint 1) onto the shelf and the ball, hold at two force
  # levels, release
  waypoints:
    - [0.0, 0, 0.0, 0, 0, 0, 0, 0]
    - [0.3, 0, 0.0, 0, 0, 0, 0, 0]
    - [1.5, 0, 0.41, 0, 0, 0, 0, 0]
    - [2.8, 0, 0.41, 0, 0, 0, 0, 0]
    - [3.2, 0, 0.42, 0, 0, 0, 0, 0]
    - [4.5, 0, 0.42, 0, 0, 0, 0, 0]
    - [5.5, 0, 0.0, 0, 0, 0, 0, 0]
