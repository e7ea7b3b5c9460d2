"""Benchmarks behind `roverd bench`: each figure measured against a baseline in the same process."""
