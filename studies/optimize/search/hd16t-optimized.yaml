# yaml-language-server: $schema=../schemas/schedule.schema.json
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
    - 14.2291
    - 17.0181
    downshift_speed_mph:
    - 10.8064
    - 10.942
  - from_gear: 2
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 17.7833
    - 28.92
    downshift_speed_mph:
    - 16.5862
    - 25.9669
  - from_gear: 3
    pedal_pct:
    - 0.0
    - 100.0
    upshift_speed_mph:
    - 28.6132
    - 39.9513
    downshift_speed_mph:
    - 25.8502
    - 33.3965
derivation:
  method: scipy.optimize.differential_evolution over α and the speed–throttle lines (docs/model.md §14)
  hdpt_version: 0.5.0
  vehicle: hd16t
  vehicle_sha256: 81381861638a9f19bcd39a681e3f772a05bc963c1928913240aad1c3c8f7abac
  alpha_deg: 72.9893
  result: the best point the search evaluated
  cycles:
  - ftp75
  - us06
  - udds
  weights:
  - 0.3333333333333333
  - 0.3333333333333333
  - 0.3333333333333333
  objective: 0.968478063734006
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
  - 72.98934403412198
  - 0.6264854794047952
  - 0.9407267482642918
  - 3.422693031750282
  - 6.076133626318915
  - 0.24884752730376258
  - 0.9544331698851043
  - 1.1970469283335254
  - 2.9531320309361595
  - 0.37162996020696454
  - 0.7235409543570758
  - 2.7630259167009084
  - 6.554773739211617
