"""companion: a MAVLink companion-computer service for safe UAV paths over real terrain.

Implements Chang, Ye, Ma, Chen, "Research on Hybrid Path Planning Algorithms for UAVs in
Complex Environments" (EAI Endorsed Trans. Scalable Inf. Syst. 12(3), 2025): ASPSO global
planning (section 3) and ECAVF local avoidance (section 4), wired to PX4 / ArduPilot over
MAVLink. See docs/architecture.md for the map of the package.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
