"""companion.export"""
