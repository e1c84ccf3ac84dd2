# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: hhddt_cruise_smooth
description: 'Smoothed HHDDT-cruise-like trace shipped in FASTSim (not the CARB HHDDT Cruise schedule). Kept as
  shipped: its second sample is at 69.5 s, so the first 69.5 s interpolate from standstill to 0.89 m/s'
source: FASTSim 2.1.5 wheel resources, values copied verbatim. Header renamed to hdpt's column names; values unchanged.
licence: From FASTSim (NREL/Alliance for Energy Innovation), Apache License 2.0.
csv: hhddt_cruise_smooth.csv
