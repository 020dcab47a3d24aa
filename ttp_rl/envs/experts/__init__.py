"""Scripted experts for ttp_rl's tasks (one per task file); imported lazily."""
