# yaml-language-server: $schema=../../../schemas/schedule.schema.json
schema_version: 1
name: hd16t-optimized
description: Speed–throttle lines optimised with α = 72.99° (run it with --alpha 72.99)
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
    - 10.8081
    - 16.8804
    downshift_speed_mph:
    - 9.612
    - 11.7381
  - from_gear: 2
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 18.1608
    - 28.8535
    downshift_speed_mph:
    - 15.9546
    - 23.6291
  - from_gear: 3
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 32.8187
    - 36.2324
    downshift_speed_mph:
    - 29.2804
    - 30.1378
derivation:
  method: scipy.optimize.differential_evolution over α and the speed–throttle lines (docs/model.md §14)
  hdpt_version: 0.5.0
  vehicle: hd16t
  vehicle_sha256: 9ba997b62225e9b52b4ea71d2cb1163b8879134115039636aa9f0eece2f3cf33
  alpha_deg: 72.9885
  result: the best point the search evaluated
  cycles:
  - ftp75
  - us06
  - udds
  weights:
  - 0.3333333333333333
  - 0.3333333333333333
  - 0.3333333333333333
  objective: 0.9679085909616062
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
  - 72.988492596105
  - 0.19551017546228683
  - 0.9509041496212709
  - 1.1961828278884203
  - 5.142216970877937
  - 0.2731517096478543
  - 0.9470142830628684
  - 2.206230434464552
  - 5.224309753212361
  - 0.5402683719313839
  - 0.29775379288982323
  - 3.538339106810572
  - 6.094614305400263
