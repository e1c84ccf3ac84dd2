# yaml-language-server: $schema=../schemas/cycle.schema.json
schema_version: 1
name: ftp75
description: FTP-75 (EPA Federal Test Procedure), phases 1-3 without the hot soak
source: 'Values from FASTSim (NREL) resources, Apache-2.0 package; mph recovered and re-multiplied by exactly 0.44704
  (see shared/cycles-data/README.md). FTP-75 built from UDDS: rows 0-1369 then UDDS 1-505 appended at 1370-1874;
  the 10-minute hot soak is omitted. Header renamed to hdpt''s column names; values unchanged.'
licence: 'US government data (EPA dynamometer driving schedules, 40 CFR 86 App. I / 40 CFR 600 App. I): public domain.'
csv: ftp75.csv
