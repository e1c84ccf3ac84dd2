# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: udds
description: EPA Urban Dynamometer Driving Schedule (UDDS, LA-4); hdpt's 'urban' cycle (the paper does not identify
  its urban cycle)
source: Values from FASTSim (NREL) resources, Apache-2.0 package; mph recovered and re-multiplied by exactly 0.44704
  (see shared/cycles-data/README.md). Header renamed to hdpt's column names; values unchanged.
licence: 'US government data (EPA dynamometer driving schedules, 40 CFR 86 App. I / 40 CFR 600 App. I): public domain.'
csv: udds.csv
