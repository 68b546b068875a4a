"""The SAC policy of thesis §4.3.3 as stable-baselines3 parts (networks.py: torch modules; sb3.py: the SB3
policy class and the Table 4.1 hyper-parameters)."""
