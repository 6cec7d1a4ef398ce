# Scenario of bags/sample_change: dry rail, damp leaves, oil, dry again (20 s at 30 m/s).
duration: 20.0
speed: 30.0
seed: 3
segments:
  - {start: 0.0, curve: C_A}
  - {start: 5.0, curve: leaves}
  - {start: 10.0, curve: C_H}
  - {start: 15.0, curve: C_E}
curves:
  leaves: {peak_adhesion: 0.07}
