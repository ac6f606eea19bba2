"""muscles"""
