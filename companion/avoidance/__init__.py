"""companion.avoidance"""
