# Free-space "shaking" of joint 0 (no contact) with the transparent coupling and inertia
# scaling eta (paper fig 5). 0.5 Hz, 1 rad: well below the lightly damped transparent +
# observer mode near 9-10 rad/s, so the human torque is inertial and the apparent inertia
# clean.
name: inertia-scaling
duration: 8.0
coupling: !TransparentCoupling {eta: 0.65}
walls: []
human: !ImpedanceHand
  waypoints: [[0.0, 0.0, 0.0]]
  sine: {amplitude: [1.0, 0.0], frequency: 0.5, start: 0.5, stop: 7.0, ramp: 0.5}
