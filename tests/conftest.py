"Shared test setup: one torch thread (small ops on a loaded 2-core machine collapse with 2; see 03_envs and 05_planning)."
import torch
torch.set_num_threads(1)
