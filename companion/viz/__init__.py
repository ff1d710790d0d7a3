"""companion.viz"""
