# A contact hold (the sweeps' stability study): the hand moves into the paper's wall
# (proxy joint 0 > 0.75 rad) and holds its set-point 2 rad past it, the deepest hold of the
# contact task, from 1.5 s to the end. With a constant input the loop either settles to the
# hold's equilibrium or oscillates; `vtc sweep contact-hold --grid human.stiffness=...`
# maps which, against the linear analysis at the same equilibrium.
name: contact-hold
duration: 6.0
coupling: !VirtualCoupling {}
walls:
  - {joint: 0, position: 0.75, side: 1}
human: !ImpedanceHand
  stiffness: [0.1, 0.1]
  damping: [0.02, 0.02]
  # [t, q_0, q_1]: rest, move into the wall, hold
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.3, 0.0, 0.0]
    - [1.5, 2.75, 0.0]
