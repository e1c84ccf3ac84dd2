# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: nycc
description: EPA New York City Cycle
source: EPA published schedule file (huddscol.txt / nycccol.txt), mph × 0.44704, checked row by row against ADVISOR's
  copy. Header renamed to hdpt's column names; values unchanged.
licence: US government data (EPA schedule files), public domain.
csv: nycc.csv
