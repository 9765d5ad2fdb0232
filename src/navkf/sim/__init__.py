"""The seed's scenario: a point moving on a line, a noisy accelerometer, a noisy aid."""

from navkf.sim.profiles import PROFILES, Profile, profile
from navkf.sim.scenario import SimBlock, SimConfig, Simulator, simulate

__all__ = ["PROFILES", "Profile", "SimBlock", "SimConfig", "Simulator", "profile", "simulate"]
