"""companion.messaging"""
