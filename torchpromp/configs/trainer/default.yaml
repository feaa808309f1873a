# Lightning Fabric settings for the EM loop.
accelerator: cpu      # cpu | cuda | auto
devices: 1            # >1: DDP, each process takes a shard of the demos
strategy: auto        # auto picks ddp_spawn (gloo on CPU) when devices > 1, ddp on several nodes
num_nodes: 1          # machines; with > 1, start train.py on each through torchrun or SLURM
log_every: 1          # log lower bound, mixture weights, responsibility entropy every n iterations
progress: ${progress} # the EM progress bar (the top-level progress= switch)
