# yaml-language-server: $schema=../schemas/schedule.schema.json
schema_version: 1
name: citybus_engine_speed
description: Engine-speed schedule for vehicles/citybus.yaml (the paper's Table 2 thresholds on turbine speed).
source: Thresholds of the paper's Table 2, reused unchanged for the bus (estimate).
kind: engine_speed
min_time_in_gear_s: 2.0
engine_speed:
  signal: turbine
  upshift_rpm: [1300, 1500, 1800]
  downshift_rpm: [700, 900, 1000]
