"""Command line and shared plumbing of the congestion-aware evacuation system."""
