# Your own recordings in two streams, one file of each per trial (a human by motion capture,
# a robot by its controller, other rates): the second interpolated at the first's times.
#   data=csv_streams data.path=DIR data.pattern="*_mocap.csv" data.second_pattern="*_robot.csv"
#   data.observed=[hx,hy,hz]
_target_: torchpromp.data.streams_from_csv_dir
path: ???
pattern: ???          # the observed (human) stream's files, e.g. "*_mocap.csv"
second_pattern: ???   # the other stream's files, e.g. "*_robot.csv"
time_column: time
second_time_column: null  # the second stream's time column (null: time_column)
observed: null
clock: shared    # or start: each trial's streams started together (other clocks); or seconds
labels: null     # or each trial's task, in sorted order of the first stream's files
missing: error   # or interpolate: empty / NaN cells (occlusions) filled linearly in time
rest: keep       # or trim: cut the rest before and after each movement (tp.data.trim_rest)
columns: null         # or the first stream's DoF columns to load (others, e.g. a frame counter, are not)
second_columns: null  # the same for the second stream
check_names: true     # the i-th files of both streams must be one trial (trial_03_mocap / trial_03_robot)
