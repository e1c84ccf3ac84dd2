# yaml-language-server: $schema=../schemas/schedule.schema.json
schema_version: 1
name: hd16t_speed_throttle
description: >-
  A hand-made speed–throttle schedule for vehicles/hd16t.yaml: early upshifts at light pedal, late
  upshifts at full pedal, 3 mph hysteresis. Not optimised; `hdpt derive-schedule` derives the
  fuel-optimal one.
source: >-
  Engineering estimate. In hd16t each gear covers about 8.2 / 14.0 / 21.1 / 29.3 mph per 1,000 turbine
  rpm; the lines put the upshift between about 1,000 rpm (light pedal) and 1,700 rpm (full pedal).
kind: speed_throttle
min_time_in_gear_s: 2.0
min_upshift_speed_mph: 6.0
speed_throttle:
  hysteresis_mph: 3.0
  lines:
    - {from_gear: 1, pedal_pct: [0, 30, 100], upshift_speed_mph: [8.5, 9.5, 14.0]}
    - {from_gear: 2, pedal_pct: [0, 30, 100], upshift_speed_mph: [15.0, 17.0, 24.0]}
    - {from_gear: 3, pedal_pct: [0, 30, 100], upshift_speed_mph: [23.0, 26.0, 36.0]}
