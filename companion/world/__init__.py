"""companion.world"""
