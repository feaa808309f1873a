# Evaluations of a checkpoint (torchpromp.evaluation.evaluate_model).
evaluations: [reconstruction, recognition, figures]
fractions: [1.0, 0.4]
