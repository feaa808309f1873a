# Evaluations of a checkpoint (torchpromp.evaluation.evaluate_model).
evaluations: [reconstruction, recognition, figures]
fractions: [1.0, 0.4]
# which demos: val (held out by train.py, the default), train (fitted on) or all
split: val
# torch intra-op threads while evaluating (many small ops: 1 is fastest on small machines)
threads: 1
