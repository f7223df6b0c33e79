# rl_zoo3 hyperparameters of dzarm/DeadZoneArmTrack-v0: the settings of sweeps/benchmark-ppo.toml
# (tuned within an equal budget, docs/tuning.md). With rl_zoo3 installed
# (pip install "deadzone-arm[zoo]"):
#   python -m rl_zoo3.train --algo ppo --env dzarm/DeadZoneArmTrack-v0 --gym-packages dzarm.envs \
#       -conf hyperparams/ppo.yml
# rl_zoo3 steps 16 single envs in a DummyVecEnv, much slower than `dzarm train`'s native vector
# env (README, "Pure RL on the Track task"); the budget is the manifest's.
dzarm/DeadZoneArmTrack-v0:
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(log_std_init=-2.0, net_arch=[64, 64])"
