"""acoustics"""
