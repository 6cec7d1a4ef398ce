# Mamdani fuzzy inference system of the adhesion estimator (paper section 3, Table 2, Figs. 4-7),
# as data for wheelrail_monitor.fis.load_fis. Schema and every design choice: docs/fis.md.
#
# Inputs r1..r4: windowed RMS of the residual of Kalman filters 1..4, normalised so that the
# vector (r1..r4) has unit length (paper eq. 4). torque: adhesion-equivalent torque ratio
# T / (W r0) (T tractive torque [N m], W axle load [N], r0 wheel radius [m]); at saturation it is
# close to the peak adhesion of the rail condition. Output level: 0..100, lower = more adhesion,
# mapped to an adhesion fraction by adhesion_map.
#
# The residual membership functions are the part to retune against the real Kalman bank: change
# the params below (and reference_patterns, the typical residuals per rail condition) and rerun
# `pytest test/test_fis.py`, which checks the whole chain on those patterns.
name: wheelrail_adhesion
description: paper FIS reconstructed (Table 2 rows 1-11 plus coverage rules 12-15)
inference: {and: min, or: max, implication: min, aggregation: max, defuzzification: centroid}
torque_input: torque

inputs:
  r1:
    description: normalised residual of filter 1
    universe: [0.0, 1.0, 0.01]
    terms:
      # Fig. 5: 0.6 is fully High; 0.35 is half Moderate, half High.
      Low:      {mf: trapmf, params: [0.0, 0.0, 0.12, 0.20]}
      Moderate: {mf: trapmf, params: [0.12, 0.20, 0.25, 0.45]}
      High:     {mf: trapmf, params: [0.25, 0.45, 1.0, 1.0]}
  r2:
    description: normalised residual of filter 2
    universe: [0.0, 1.0, 0.01]
    terms:
      # Table 1: 0.10-0.25 on every curve but C_H (0.40).
      Low:      {mf: trapmf, params: [0.0, 0.0, 0.25, 0.32]}
      Moderate: {mf: trapmf, params: [0.25, 0.32, 0.45, 0.55]}
      High:     {mf: trapmf, params: [0.45, 0.55, 1.0, 1.0]}
  r3:
    description: normalised residual of filter 3
    universe: [0.0, 1.0, 0.01]
    terms:
      # Table 1: 0.80-0.95 on every curve but C_H (0.12).
      Low:      {mf: trapmf, params: [0.0, 0.0, 0.20, 0.45]}
      Moderate: {mf: trimf,  params: [0.20, 0.45, 0.75]}
      High:     {mf: trapmf, params: [0.45, 0.75, 1.0, 1.0]}
  r4:
    description: normalised residual of filter 4
    universe: [0.0, 1.0, 0.01]
    terms:
      # Table 1: 0.15-0.40 on dry/wet curves, 0.2-0.6 on C_G/C_C, 0.6-0.72 on C_D/C_H.
      Low:      {mf: trapmf, params: [0.0, 0.0, 0.30, 0.40]}
      Moderate: {mf: trapmf, params: [0.30, 0.40, 0.50, 0.60]}
      High:     {mf: trapmf, params: [0.50, 0.60, 1.0, 1.0]}
  torque:
    description: adhesion-equivalent torque ratio T / (W r0)
    universe: [0.0, 0.5, 0.005]
    terms:
      # One level per peak adhesion of Table 1 (C_H/C_L 0.03, C_D 0.05, C_C 0.10, C_G 0.15,
      # C_B 0.20, C_F 0.25, C_E 0.35) plus the ends of the design range 0.02 and 0.45 (C_A 0.40
      # is the T7/T8 midpoint). Neighbours cross at 0.5 (a Ruspini partition), so the firing
      # strengths of two neighbouring levels interpolate linearly between their centres.
      T0: {mf: trapmf, params: [0.0, 0.0, 0.02, 0.03]}
      T1: {mf: trimf, params: [0.02, 0.03, 0.05]}
      T2: {mf: trimf, params: [0.03, 0.05, 0.10]}
      T3: {mf: trimf, params: [0.05, 0.10, 0.15]}
      T4: {mf: trimf, params: [0.10, 0.15, 0.20]}
      T5: {mf: trimf, params: [0.15, 0.20, 0.25]}
      T6: {mf: trimf, params: [0.20, 0.25, 0.35]}
      T7: {mf: trimf, params: [0.25, 0.35, 0.45]}
      T8: {mf: trapmf, params: [0.35, 0.45, 0.5, 0.5]}

output:
  name: level
  description: adhesion level, 0 = most adhesion, 100 = none (Fig. 7)
  universe: [0.0, 100.0, 1.0]
  terms:
    # One narrow, equal-width, non-overlapping trapezoid per torque level, centred where
    # adhesion_map gives that level's adhesion: the centroid of the clipped, max-aggregated
    # terms is then (to within the 1-unit ramps) the firing-weighted mean of the centres.
    mu45: {mf: trapmf, params: [8.0, 9.0, 11.0, 12.0]}    # mu >= 40 %   (C_A and above)
    mu35: {mf: trapmf, params: [23.0, 24.0, 26.0, 27.0]}  # 40 % >= mu >= 20 % (C_E)
    mu25: {mf: trapmf, params: [33.0, 34.0, 36.0, 37.0]}  # 40 % >= mu >= 20 % (C_F)
    mu20: {mf: trapmf, params: [38.0, 39.0, 41.0, 42.0]}  # mu = 20 %    (C_B)
    mu15: {mf: trapmf, params: [48.0, 49.0, 51.0, 52.0]}  # 20 % >= mu >= 10 % (C_G)
    mu10: {mf: trapmf, params: [58.0, 59.0, 61.0, 62.0]}  # 20 % >= mu >= 10 % (C_C)
    mu05: {mf: trapmf, params: [73.0, 74.0, 76.0, 77.0]}  # mu = 5 %     (C_D)
    mu03: {mf: trapmf, params: [83.0, 84.0, 86.0, 87.0]}  # mu < 5 %     (C_H, C_L)
    mu02: {mf: trapmf, params: [88.0, 89.0, 91.0, 92.0]}  # mu < 5 %

# (output, adhesion) anchors, output increasing, adhesion decreasing. Anchors sit at every
# output term centre, so the map is linear between neighbouring centres. Paper: 50 -> 15 %,
# 44 -> ~18 % (here 0.18), 55 -> ~12 % (here 0.125).
adhesion_map:
  - [0.0, 0.50]
  - [10.0, 0.45]
  - [25.0, 0.35]
  - [35.0, 0.25]
  - [40.0, 0.20]
  - [50.0, 0.15]
  - [60.0, 0.10]
  - [75.0, 0.05]
  - [85.0, 0.03]
  - [90.0, 0.02]
  - [100.0, 0.0]

# Table 2 as reconstructed (docs/fis.md, "Rule base"). A list cell is an OR of terms (the
# merged cells of the paper), an absent input or "any" is any term. Readings of the garbled
# source: a multi-word cell is the OR of its words, "Low Moderate High" is any; an O/P label
# equal to the neighbouring row's is that row's merged cell spilling over; each row's O/P is the
# output term of its torque level (one term per level); "To" is T0.
rules:
  # printed: Low | Low High | High | Low | T8 | mu >= 40 %   (F-2 "High" = F-3 bleeding over)
  - if: {r1: Low, r2: Low, r3: High, r4: Low, torque: T8}
    then: mu45
    note: Table 2 row 1 (C_A, mu >= 40 %)
  # printed: Low | Low High | High | Low Moderate | T7 | 40 % >= mu >= 20 %, mu >= 40 % (spill)
  - if: {r1: Low, r2: Low, r3: High, r4: [Low, Moderate], torque: T7}
    then: mu35
    note: Table 2 row 2 (C_E, 35 %)
  # printed: Low | Low Moderate | High | Low | T6 | 40 % >= mu >= 20 %, mu = 20 % (spill)
  - if: {r1: Low, r2: [Low, Moderate], r3: High, r4: Low, torque: T6}
    then: mu25
    note: Table 2 row 3 (C_F, 25 %)
  # printed: Low | Low Moderate | High | Low Moderate | T5 | mu = 20 %
  - if: {r1: Low, r2: [Low, Moderate], r3: High, r4: [Low, Moderate], torque: T5}
    then: mu20
    note: Table 2 row 4 (C_B, 20 %)
  # printed: Low | Low | High | Low Moderate High | T4 | 20 % >= mu >= 10 %, mu = 20 % (spill)
  - if: {r1: Low, r2: Low, r3: High, r4: any, torque: T4}
    then: mu15
    note: Table 2 row 5 (C_B-like residuals at T4 torque)
  # printed: Low Moderate | Low | Moderate High | Low Moderate High | T3 | 20 % >= mu >= 10 %
  - if: {r1: [Low, Moderate], r2: Low, r3: [Moderate, High], r4: any, torque: T3}
    then: mu10
    note: Table 2 row 6 (C_C, 10 %)
  # printed: Moderate | Low | High | Low Moderate High | T4 | 20 % >= mu >= 10 %, mu = 20 % (spill)
  - if: {r1: Moderate, r2: Low, r3: High, r4: any, torque: T4}
    then: mu15
    note: Table 2 row 7 (C_G, 15 %)
  # printed: Moderate High | Low | Low Moderate | High | T2 | mu = 5 %
  - if: {r1: [Moderate, High], r2: Low, r3: [Low, Moderate], r4: High, torque: T2}
    then: mu05
    note: Table 2 row 8 (C_D side of the C_D - C_H transition)
  # printed: Moderate | Low | Moderate High | High | T2 | mu = 5 %, 10 % >= mu >= 5 % (T2-T3 range)
  - if: {r1: Moderate, r2: Low, r3: [Moderate, High], r4: High, torque: T2}
    then: mu05
    note: Table 2 row 9 (C_D, 5 %)
  # printed: High | Moderate High | Low | High | T1 | mu < 5 %, mu = 5 % (spill)
  - if: {r1: High, r2: [Moderate, High], r3: Low, r4: High, torque: T1}
    then: mu03
    note: Table 2 row 10 (C_H, 3 %)
  # printed: High | Moderate High | Low | High | To | mu < 5 %
  - if: {r1: High, r2: [Moderate, High], r3: Low, r4: High, torque: T0}
    then: mu02
    note: Table 2 row 11 (below C_H)
  # Added so that both neighbouring levels fire on the residuals between their curves (else the
  # output jumps to one level instead of interpolating); the paper does this for T4 (rows 5, 7).
  - if: {r1: Moderate, r2: Low, r3: [Moderate, High], r4: [Moderate, High], torque: T2}
    then: mu05
    note: added - C_C to C_D transition (r4 still Moderate near 7.5 %)
  - if: {r1: [Moderate, High], r3: [Low, Moderate], r4: High, torque: T2}
    then: mu05
    note: added - C_D to C_H transition, any r2
  - if: {r1: [Moderate, High], r3: [Low, Moderate], r4: High, torque: T1}
    then: mu03
    note: added - C_D to C_H transition, any r2
  - if: {r1: Moderate, r2: Low, r3: High, r4: any, torque: T5}
    then: mu20
    note: added - C_B to C_G transition (r1 already Moderate above 15 %)

# Typical residual patterns at saturation (paper Table 1; r4 ranges replaced by their midpoint),
# in the order r1, r2, r3, r4. Used by the tests and FisDefinition.typical_residuals; retune
# with the real Kalman bank together with the residual membership functions.
reference_patterns:
  - {name: C_A, adhesion: 0.40, residuals: [0.08, 0.20, 0.95, 0.25]}
  - {name: C_E, adhesion: 0.35, residuals: [0.09, 0.20, 0.95, 0.30]}
  - {name: C_F, adhesion: 0.25, residuals: [0.12, 0.25, 0.90, 0.20]}
  - {name: C_B, adhesion: 0.20, residuals: [0.08, 0.20, 0.90, 0.30]}
  - {name: C_G, adhesion: 0.15, residuals: [0.22, 0.15, 0.80, 0.40]}
  - {name: C_C, adhesion: 0.10, residuals: [0.25, 0.10, 0.80, 0.40]}
  - {name: C_D, adhesion: 0.05, residuals: [0.32, 0.12, 0.80, 0.625]}
  - {name: C_H, adhesion: 0.03, residuals: [0.50, 0.40, 0.12, 0.72]}
