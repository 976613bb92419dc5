"""Trains stable-baselines3 PPO on a CortexMT pixel task for a short budget; prints steps/s.

python examples/sb3_ppo.py                   # 3 frames as one (96, 96, 9) image: NatureCNN
python examples/sb3_ppo.py --layout frames   # the default (3, 96, 96, 3): flattened MLP
"""

import argparse
import time

import gymnasium as gym
import torch
from stable_baselines3 import PPO

import cortexmt  # noqa: F401  (registers the CortexMT/... ids)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="dmc-walker-walk")
parser.add_argument("--layout", choices=["channels", "frames"], default="channels")
parser.add_argument("--steps", type=int, default=512, help="environment steps to train")
parser.add_argument("--image-size", type=int, default=96)
parser.add_argument("--torch-threads", type=int, help="default: torch's own choice")
args = parser.parse_args()
if args.torch_threads:
    torch.set_num_threads(args.torch_threads)

env = gym.make(f"CortexMT/{args.task}-v0", image_size=args.image_size, pixel_layout=args.layout)
model = PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=4, seed=0)
parameters = sum(p.numel() for p in model.policy.parameters())
extractor = type(model.policy.features_extractor.extractors["pixels"]).__name__
print(
    f"{args.task}, pixels {env.observation_space['pixels'].shape} -> {extractor}, "
    f"{parameters:,} policy parameters"
)
start = time.perf_counter()
model.learn(total_timesteps=args.steps)
elapsed = time.perf_counter() - start
print(
    f"{model.num_timesteps} steps in {elapsed:.1f} s: {model.num_timesteps / elapsed:.0f} steps/s"
)
env.close()
