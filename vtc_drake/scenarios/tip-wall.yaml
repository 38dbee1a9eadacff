# The tool tip presses a Cartesian wall (a half-space) whose normal is at an angle to the
# motion of every joint: the proxy's end-effector capsule meets the plane through (0, 1.5) m
# tilted by 20 degrees from the x axis, so the contact force loads both joints through the
# tip's Jacobian. The hand
# drives joint 0 into the wall and holds at two force levels, then releases; everything else
# is the paper's parameters. `vtc simulate tip-wall --coupling transparent` runs it with the
# transparent coupling.
name: tip-wall
duration: 6.0
coupling: !VirtualCoupling {}
objects:
  - !HalfSpace
    name: wall
    # the half-space z <= 0 of this frame: its outward normal (the frame's z) points back
    # towards the arm's base, tilted 20 degrees from -y
    pose:
      translation: [0.0, 1.5, 0.0]
      rotation: !Rpy { deg: [90.0, 0.0, -20.0] }
    point_contact_stiffness: 4.0
    hunt_crossley_dissipation: 0.0
    onset: {enabled: true, pulse_gain: 0.005, pulse_duration: 0.01}
human: !ImpedanceHand
  stiffness: [0.1, 0.1]
  damping: [0.02, 0.02]
  # [t, q_0, q_1]: approach, hold at 1.5 and at 2.0 rad (the wall stops the proxy near
  # q_0 = 0.37 rad), release, rest
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.3, 0.0, 0.0]
    - [1.0, 1.5, 0.0]
    - [2.5, 1.5, 0.0]
    - [3.0, 2.0, 0.0]
    - [4.2, 2.0, 0.0]
    - [5.2, 0.0, 0.0]
