"""companion.geo"""
