"""SAC variants the baselines need (PER: importance-weighted critic, priority write-back)."""
