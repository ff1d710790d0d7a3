"""companion.mavlink"""
