MODULE EGM_DMP
    ! Joint position guidance of one YuMi arm by egm-dmp (one copy per arm task:
    ! T_ROB_R with ROB_R and "EGM_R", T_ROB_L with ROB_L and "EGM_L").
    !
    ! Controller configuration (topic Communication, type UDP Unicast Device),
    ! restart the controller after a change:
    !   Name "EGM_R", Type UDPUC, Remote Address <PC IP>, Remote Port 6512
    !   Name "EGM_L", Type UDPUC, Remote Address <PC IP>, Remote Port 6511
    ! Topic Motion, type External Motion Interface Data: use a set with
    ! Level = Filtering and Default Proportional Position Gain = 5 ("default").
    ! Contact estimation needs EgmRobot.torqueRef, which the controller fills
    ! only at Level = Raw: then use a set with Level = Raw instead (Raw adds the
    ! corrections just before the servos, so keep \LpFilter below).
    !
    ! egm-dmp must be running before EGMRunJoint starts: the controller sends
    ! the first EgmRobot and the daemon answers it by holding the measured pose.

    ! Convergence windows [deg] on (reference - actual). With \CondTime very
    ! large the instruction never ends by itself; the daemon holds the goal,
    ! and the operator (or a TRAP) calls EGMStop.
    CONST egm_minmax window := [-0.5, 0.5];
    ! Start configuration (a fine point is required before EGM motion).
    CONST jointtarget home := [[0, -130, 30, 0, 40, 0], [-135, 9E9, 9E9, 9E9, 9E9, 9E9]];
    VAR egmident egm_id;

    PROC main()
        MoveAbsJ home, v100, fine, tool0;
        EGMReset egm_id;
        EGMGetId egm_id;
        ! \CommTimeout [s]: raise ERR_UDPUC_COMM when the daemon stops answering.
        EGMSetupUC ROB_R, egm_id, "default", "EGM_R" \Joint \CommTimeout:=1;
        ! \SampleRate:=4 is the 250 Hz cycle (multiples of 4 ms).
        ! \LpFilter [Hz] filters the EGM speed contribution.
        ! \MaxSpeedDeviation [deg/s]: the default 1 deg/s makes motions crawl;
        ! 90 deg/s lets the DMP's speed through while still bounding jumps.
        ! \MaxPosDeviation [deg] from the start point, all joints.
        EGMActJoint egm_id
            \Tool:=tool0
            \J1:=window \J2:=window \J3:=window \J4:=window \J5:=window \J6:=window \J7:=window
            \LpFilter:=20
            \SampleRate:=4
            \MaxPosDeviation:=1000
            \MaxSpeedDeviation:=90;
        ! \CondTime [s]: time inside the windows before the instruction ends.
        ! \RampInTime [s]: from start to full tracking of position and speed.
        ! \PosCorrGain: 1 = position and speed references (0 would be pure speed control).
        EGMRunJoint egm_id, EGM_STOP_HOLD
            \J1 \J2 \J3 \J4 \J5 \J6 \J7
            \CondTime:=1E9
            \RampInTime:=0.05
            \PosCorrGain:=1;
        EGMReset egm_id;
    ERROR
        IF ERRNO = ERR_UDPUC_COMM THEN
            ! The daemon went silent for \CommTimeout: stop here, keep the pose.
            TPWrite "EGM: no data from egm-dmp";
            EGMReset egm_id;
            TRYNEXT;
        ENDIF
    ENDPROC
ENDMODULE
