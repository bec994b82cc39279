"""Reusable meta-RL parts: task encoder, multi-task buffers, task scheduling and meta-blending."""
