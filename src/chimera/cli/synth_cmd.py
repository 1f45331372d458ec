"""(placeholder: command module to be written)"""
