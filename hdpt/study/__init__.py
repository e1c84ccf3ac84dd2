"""The paper's studies (docs/model.md §9): derive a fuel-optimal schedule, sweep α, compare schedules."""
