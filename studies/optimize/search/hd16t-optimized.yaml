# yaml-language-server: $schema=../../../schemas/schedule.schema.json
schema_version: 1
name: hd16t-optimized
description: Speed–throttle lines optimised with α = 73.00° (run it with --alpha 73.00)
source: hdpt 0.5.0 optimize (scipy differential evolution)
kind: speed_throttle
min_time_in_gear_s: 2.0
min_upshift_speed_mph: 5.0
allow_skips: false
upshift_force_reserve_pct: 10.0
speed_throttle:
  hysteresis_mph: 3.0
  lines:
  - from_gear: 1
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 11.1618
    - 16.9119
    downshift_speed_mph:
    - 8.7211
    - 9.9856
  - from_gear: 2
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 18.4896
    - 28.0496
    downshift_speed_mph:
    - 17.2749
    - 25.0207
  - from_gear: 3
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 29.5496
    - 37.0637
    downshift_speed_mph:
    - 24.6952
    - 29.407
derivation:
  method: scipy.optimize.differential_evolution over α and the speed–throttle lines (docs/model.md §14)
  hdpt_version: 0.5.0
  vehicle: hd16t
  vehicle_sha256: 9ba997b62225e9b52b4ea71d2cb1163b8879134115039636aa9f0eece2f3cf33
  alpha_deg: 72.9951
  result: the best point the search evaluated
  cycles:
  - ftp75
  - us06
  - udds
  weights:
  - 0.3333333333333333
  - 0.3333333333333333
  - 0.3333333333333333
  objective: 0.9665552754009523
  objective_terms: Σ w·fuel/fuel_baseline + penalties (tracking, RMS error, shifts over the cap)
  baseline:
    alpha_deg: 40.0
    schedule: baseline_engine_speed
  start:
    alpha_deg: 65.0
    schedule: derived
  seed: 1
  evaluations: 1950
  budget: 2000
  popsize: 5
  shift_cap: 1.2
  stepping: adaptive
  x:
  - 72.995055315929
  - 0.24006585289856947
  - 0.9532463838313465
  - 2.440744085346535
  - 6.926251213612915
  - 0.29431653062104834
  - 0.8720937461911468
  - 1.2146961910196437
  - 3.028867281048438
  - 0.4091767429146943
  - 0.5099886204018916
  - 4.854427836479123
  - 7.6566937881134
