"""zform.team"""
