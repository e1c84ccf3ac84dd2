# yaml-language-server: $schema=../schemas/schedule.schema.json
schema_version: 1
name: baseline_engine_speed
description: >-
  The paper's traditional baseline (its Table 2): upshift 1→2, 2→3, 3→4 at 1,300 / 1,500 / 1,800 rpm,
  downshift 2→1, 3→2, 4→3 at 700 / 900 / 1,000 rpm.
source: >-
  Wang, Zhu & Zhang (2013), Int. J. Powertrains 2(1), Table 2. The paper does not say which shaft's
  speed is meant; with a torque converter the gearbox input (turbine) speed is used, because the
  engine flares to converter stall at launch and would upshift at once (docs/model.md §8). Set
  `signal: engine` for the literal reading. Minimum time in gear 2 s is an estimate (docs/model.md §12).
kind: engine_speed
min_time_in_gear_s: 2.0
min_upshift_speed_mph: 0.0
engine_speed:
  signal: turbine
  upshift_rpm: [1300, 1500, 1800]
  downshift_rpm: [700, 900, 1000]
