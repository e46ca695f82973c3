"""Stages: plain functions and small classes over episodes, frames and samples, with no global
state, so the embedded and Ray engines can place them anywhere."""
