# Your own recordings: one CSV per demo. Both are required:
#   data=csv_dir data.path=DIR data.observed=[human_x,human_y,human_z]
# (the observed = human columns; every other non-time column is inferred).
_target_: torchpromp.Demonstrations.from_csv_dir
path: ???
time_column: time
pattern: "*.csv"  # the demos' file names (e.g. "*_mocap.csv" when the folder holds others)
observed: null
columns: null    # or the DoF columns to load, e.g. [human_x,...,robot_q7]: others are not read
labels: null     # or each file's task, in sorted file order, e.g. [plate,plate,screw] or [0,0,1]: evaluate.py
                 # then scores recognition (fit reads them only with use_labels=true)
missing: error   # or interpolate: empty / NaN cells (occlusions) filled linearly in time
rest: keep       # or trim: cut the rest before and after each movement (tp.data.trim_rest)
