# Default demo scenario of `make run`: dry rail, then wet, leaves, oil and back to dry,
# so that the estimate can be seen following the rail condition.
duration: 30.0
speed: 30.0
seed: 7
segments:
  - {start: 0.0, curve: C_A}     # dry, 40 %
  - {start: 6.0, curve: C_B}     # wet, 20 %
  - {start: 12.0, curve: leaves} # damp leaves, 7 %
  - {start: 18.0, curve: C_H}    # oil, 3 %
  - {start: 24.0, curve: C_E}    # drying, 35 %
curves:
  leaves: {peak_adhesion: 0.07}
