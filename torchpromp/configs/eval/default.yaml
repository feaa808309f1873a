# Evaluations of a checkpoint (torchpromp.evaluation.evaluate_model).
evaluations: [reconstruction, recognition, figures]
fractions: [1.0, 0.4]
# which demos: val (held out by train.py, the default), train (fitted on) or all
split: val
# torch intra-op threads while evaluating (many small ops: 1 is fastest on small machines)
threads: 1
# the robot whose forward kinematics give the Cartesian error of eq. (23): auto (the KUKA
# LWR 4+ when the 7 inferred DoFs are named robot_q1..robot_q7, the bundled data's
# naming), null (none), or a robot name / URDF path (tp.robotics.load_robot)
robot: auto
