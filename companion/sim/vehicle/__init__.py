"""companion.sim.vehicle"""
