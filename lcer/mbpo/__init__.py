"""Model-Based Policy Optimization (Janner et al., 2019) on the same SAC: dynamics ensemble,
model rollouts, a real/virtual replay mix."""
