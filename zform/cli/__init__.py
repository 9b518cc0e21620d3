"""zform.cli"""
