"""Replaying recorded tlogs: the re-stream and its pacing."""
