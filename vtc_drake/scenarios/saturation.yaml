# A press into the wall whose torque exceeds the device's limit (0.12 N m per joint), held,
# then released; transparent coupling (paper figs 6-7: observer.antiwindup true is fig 7,
# false the wind-up of fig 6).
name: saturation
duration: 9.0
device: {torque_limit: [0.12, 0.12]}
coupling: !TransparentCoupling {}
observer: {antiwindup: true}
walls:
  - {joint: 0, position: 0.75, side: 1}
human: !ImpedanceHand
  waypoints:
    - [0.0, 0.0, 0.0]
    - [0.3, 0.0, 0.0]
    - [1.3, 2.75, 0.0]
    - [4.5, 2.75, 0.0]
    - [6.0, 0.0, 0.0]
