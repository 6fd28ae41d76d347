uint8 POSITION = 1
uint8 VELOCITY = 2
uint8 EFFORT   = 4

uint8 NONE = 0
uint8 P    = 1
uint8 V    = 2
uint8 PV   = 3
uint8 F    = 4
uint8 PF   = 5
uint8 VF   = 6
uint8 PVF  = 7

uint8 value
