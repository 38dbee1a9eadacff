# The paper's Fig. 1 case: the proxy's first link (the "elbow" side of the arm) presses an
# obstacle while its tip is free. A sphere of radius 0.1 m stands 0.7 m from the base at
# 0.45 rad; the hand drives joint 0 into it (link 1 meets it near q_0 = 0.26 rad) and holds at
# two force levels, joint 1 held at 0, then releases. The contact force acts on link 1 only:
# it loads joint 0 through the contact point's lever and joint 1 not at all.
name: elbow-contact
duration: 6.0
coupling: !VirtualCoupling {}
objects:
  - !Sphere
    name: obstacle
    radius: 0.1
    pose:
      translation: [0.6312, 0.3045, 0.0]
    point_contact_stiffness: 20.0
    hunt_crossley_dissipation: 0.0
    onset: {enabled: true, pulse_gain: 0.02, pulse_duration: 0.01}
human: !ImpedanceHand
  stiffness: [0.1, 0.1]
  damping: [0.02, 0.02]
  # [t, q_0, q_1]: approach, hold at 0.8 and 1.1 rad, release, rest
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.3, 0.0, 0.0]
    - [1.0, 0.8, 0.0]
    - [2.5, 0.8, 0.0]
    - [3.0, 1.1, 0.0]
    - [4.2, 1.1, 0.0]
    - [5.2, 0.0, 0.0]
