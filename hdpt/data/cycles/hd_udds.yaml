# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: hd_udds
description: EPA Urban Dynamometer Driving Schedule for Heavy-Duty Vehicles (UDDSHDV, 'cycle D')
source: EPA published schedule file (huddscol.txt / nycccol.txt), mph × 0.44704, checked row by row against ADVISOR's
  copy. Header renamed to hdpt's column names; values unchanged.
licence: US government data (EPA schedule files), public domain.
csv: hd_udds.csv
