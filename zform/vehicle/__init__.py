"""zform.vehicle"""
