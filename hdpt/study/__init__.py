"""The paper's studies (MODEL.md §9): derive a fuel-optimal schedule, sweep α, compare schedules."""
