# The contact task (paper figs 3-4): approach the paper's wall (proxy joint 0 > 0.75 rad),
# press and hold at three force levels long enough for quasi-static contact (contact torques
# about 0.1-0.2 N m), release, come to rest. Everything else is the paper's parameters (the
# defaults of vtc_drake/config/schema.py). `vtc simulate contact-task --coupling transparent` runs it
# with the transparent coupling.
name: contact-task
duration: 10.0
coupling: !VirtualCoupling {}
walls:
  - {joint: 0, position: 0.75, side: 1}
human: !ImpedanceHand
  stiffness: [0.1, 0.1]
  damping: [0.02, 0.02]
  # [t, q_0, q_1]: approach, holds at 1.75, 2.75 and 2.25 rad, release, rest
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.3, 0.0, 0.0]
    - [1.2, 1.75, 0.0]
    - [2.7, 1.75, 0.0]
    - [3.2, 2.75, 0.0]
    - [4.7, 2.75, 0.0]
    - [5.1, 2.25, 0.0]
    - [6.3, 2.25, 0.0]
    - [7.5, 0.0, 0.0]
