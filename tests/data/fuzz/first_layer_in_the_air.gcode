G1 X-19.72 Y0.27 Z76.9 E4.8504 F6000
; END_LAYER_OBJECT z=76.60
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=76.80
; *** Slowing to match Min Layer Time (speed multiplier is 0.301337) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.1 [head mm/s]
G1 X-19.24 Y-0.04 Z76.9 E0
G1 X-19.24 Y-0.04 Z76.8 E0
G1 X18.78 Y-0.04 E1.1854 F1084.8
G1 X18.78 Y0.04 E1.1878
G1 X-19.16 Y0.04 E2.3708
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.1 [head mm/s]
G1 X-19.69 Y0.29 E2.3708 F6000
G1 X-19.8 Y0.21 E2.375 F904
G1 X-19.8 Y-0.35 E2.3925
G1 X-19.69 Y-0.42 E2.3966
G1 X19.16 Y-0.42 E3.608
G1 X19.16 Y0.42 E3.6341
G1 X-19.67 Y0.42 E4.845
G1 X-19.71 Y0.27 E4.8499
;
; Post-layer lift
G1 X-19.71 Y0.27 Z77.1 E4.8499 F6000
; END_LAYER_OBJECT z=76.80
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=77.00
; *** Slowing to match Min Layer Time (speed multiplier is 0.300707) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.0 [head mm/s]
G1 X-19.24 Y-0.04 Z77.1 E0
G1 X-19.24 Y-0.04 Z77 E0
G1 X18.6 Y-0.04 E1.1799 F1082.5
G1 X18.6 Y0.04 E1.1823
G1 X-19.16 Y0.04 E2.3598
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.0 [head mm/s]
G1 X-19.69 Y0.29 E2.3598 F6000
G1 X-19.8 Y0.2 E2.364 F902.1
G1 X-19.8 Y-0.35 E2.3813
G1 X-19.69 Y-0.42 E2.3853
G1 X19.16 Y-0.42 E3.5966
G1 X19.16 Y0.42 E3.6228
G1 X-19.67 Y0.42 E4.8334
G1 X-19.71 Y0.27 E4.8383
;
; Post-layer lift
G1 X-19.71 Y0.27 Z77.3 E4.8383 F6000
; END_LAYER_OBJECT z=77.00
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=77.20
; *** Slowing to match Min Layer Time (speed multiplier is 0.301384) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.1 [head mm/s]
G1 X-19.24 Y-0.04 Z77.3 E0
G1 X-19.24 Y-0.04 Z77.2 E0
G1 X18.6 Y-0.04 E1.1798 F1085
G1 X18.77 Y-0.03 E1.1852
G1 X18.63 Y0.04 E1.19
G1 X-19.16 Y0.04 E2.3684
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.1 [head mm/s]
G1 X-19.68 Y0.28 E2.3684 F6000
G1 X-19.79 Y0.2 E2.3727 F904.2
G1 X-19.79 Y-0.35 E2.3897
G1 X-19.69 Y-0.42 E2.3937
G1 X18.97 Y-0.42 E3.5992
G1 X19.15 Y-0.41 E3.6048
G1 X19.15 Y0.41 E3.6305
G1 X18.97 Y0.42 E3.636
G1 X-19.67 Y0.42 E4.841
G1 X-19.7 Y0.26 E4.8459
;
; Post-layer lift
G1 X-19.7 Y0.26 Z77.5 E4.8459 F6000
; END_LAYER_OBJECT z=77.20
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=77.40
; *** Slowing to match Min Layer Time (speed multiplier is 0.301281) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.1 [head mm/s]
G1 X-19.24 Y-0.04 Z77.5 E0
G1 X-19.24 Y-0.04 Z77.4 E0
G1 X18.6 Y-0.04 E1.1799 F1084.6
G1 X18.76 Y-0.02 E1.185
G1 X18.62 Y0.04 E1.1897
G1 X-19.16 Y0.04 E2.3679
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.1 [head mm/s]
G1 X-19.68 Y0.28 E2.3679 F6000
G1 X-19.79 Y0.2 E2.3722 F903.8
G1 X-19.79 Y-0.34 E2.389
G1 X-19.69 Y-0.42 E2.3929
G1 X18.98 Y-0.42 E3.5985
G1 X19.15 Y-0.41 E3.6038
G1 X19.14 Y0.41 E3.6292
G1 X18.98 Y0.42 E3.6344
G1 X-19.67 Y0.42 E4.8394
G1 X-19.7 Y0.26 E4.8444
;
; Post-layer lift
G1 X-19.7 Y0.26 Z77.7 E4.8444 F6000
; END_LAYER_OBJECT z=77.40
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=77.60
; *** Slowing to match Min Layer Time (speed multiplier is 0.300163) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.0 [head mm/s]
G1 X-19.24 Y-0.04 Z77.7 E0
G1 X-19.24 Y-0.04 Z77.6 E0
G1 X18.6 Y-0.04 E1.1799 F1080.6
G1 X18.81 Y-0.01 E1.1864
G1 X18.62 Y0.04 E1.1925
G1 X-19.16 Y0.04 E2.3705
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.0 [head mm/s]
G1 X-19.68 Y0.28 E2.3705 F6000
G1 X-19.78 Y0.19 E2.3748 F900.5
G1 X-19.79 Y-0.34 E2.3914
G1 X-19.69 Y-0.42 E2.3953
G1 X18.98 Y-0.42 E3.601
G1 X19.14 Y-0.4 E3.606
G1 X19.14 Y0.4 E3.6307
G1 X18.98 Y0.42 E3.6357
G1 X-19.67 Y0.42 E4.8407
G1 X-19.7 Y0.26 E4.8458
;
; Post-layer lift
G1 X-19.7 Y0.26 Z77.9 E4.8458 F6000
; END_LAYER_OBJECT z=77.60
; Reset extruder pos
G92 E0
; BEGIN_LAYER_OBJECT z=77.80
; *** Slowing to match Min Layer Time (speed multiplier is 0.299989) ***
;
; 'Loop Path', 0.6 [feed mm/s], 18.0 [head mm/s]
G1 X-19.24 Y-0.04 Z77.9 E0
G1 X-19.24 Y-0.04 Z77.8 E0
G1 X18.6 Y-0.04 E1.1799 F1080
G1 X18.78 Y-0.01 E1.1856
G1 X18.61 Y0.04 E1.1911
G1 X-19.16 Y0.04 E2.3687
;
; 'Perimeter Path', 0.5 [feed mm/s], 15.0 [head mm/s]
G1 X-19.68 Y0.28 E2.3687 F6000
G1 X-19.78 Y0.19 E2.373 F900
G1 X-19.78 Y-0.34 E2.3893
G1 X-19.69 Y-0.42 E2.3932
G1 X18.98 Y-0.42 E3.599
G1 X19.13 Y-0.39 E3.6037
G1 X19.13 Y0.39 E3.628
G1 X18.98 Y0.42 E3.6326
G1 X-19.67 Y0.42 E4.8377
G1 X-19.7 Y0.26 E4.8428
;
; Post-layer lift
G1 X-19.7 Y0.26 Z78.1 E4.8428 F6000
; END_LAYER_OBJECT z=77.80
; Reset extruder pos
