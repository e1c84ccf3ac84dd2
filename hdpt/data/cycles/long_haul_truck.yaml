# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: long_haul_truck
description: Long-haul truck day with road grade shipped in FASTSim (longHaulDriveCycle.csv); 83,042 s, 805 km
source: FASTSim 2.1.5 wheel resources, values copied verbatim. Header renamed to hdpt's column names (grade -> grade_frac);
  values unchanged.
licence: From FASTSim (NREL/Alliance for Energy Innovation), Apache License 2.0.
csv: long_haul_truck.csv
