"""zform.sim"""
