# yaml-language-server: $schema=../../schemas/schedule.schema.json
schema_version: 1
name: baseline_engine_speed_literal
description: >-
  The paper's traditional baseline (its Table 2) read literally: upshift 1→2, 2→3, 3→4 when the
  engine (crankshaft) speed exceeds 1,300 / 1,500 / 1,800 rpm, downshift 2→1, 3→2, 4→3 below
  700 / 900 / 1,000 rpm.
source: >-
  Wang, Zhu & Zhang (2013), Int. J. Powertrains 2(1), Table 2 ("engine speed"). The same thresholds as
  baseline_engine_speed, compared with the engine speed instead of the gearbox input speed; with a
  torque converter the engine flares above the turbine while the converter slips, so this baseline
  upshifts earlier under load and shifts more. Minimum time in gear 2 s is an estimate (docs/model.md §12).
kind: engine_speed
min_time_in_gear_s: 2.0
min_upshift_speed_mph: 0.0
engine_speed:
  signal: engine
  upshift_rpm: [1300, 1500, 1800]
  downshift_rpm: [700, 900, 1000]
