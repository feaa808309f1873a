# Your own recordings: one CSV per demo (data.path=DIR data.observed=[human_x,...]).
_target_: torchpromp.Demonstrations.from_csv_dir
path: ???
time_column: time
observed: null
