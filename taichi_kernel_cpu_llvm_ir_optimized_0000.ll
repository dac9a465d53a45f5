; ModuleID = 'kernel'
source_filename = "kernel"
target datalayout = "e-m:e-p270:32:32-p271:32:32-p272:64:64-i64:64-f80:128-n8:16:32:64-S128"
target triple = "x86_64-pc-linux-gnu"

%struct.RuntimeContext.7 = type { i8*, %struct.LLVMRuntime.6*, i32, i64* }
%struct.LLVMRuntime.6 = type { %struct.PreallocatedMemoryChunk.1, %struct.PreallocatedMemoryChunk.1, i8* (i8*, i64, i64)*, void (i8*)*, void (i8*, ...)*, i32 (i8*, i64, i8*, %struct.__va_list_tag.2*)*, i8*, [512 x i8*], [512 x i64], i8*, void (i8*, i32, i32, i8*, void (i8*, i32, i32)*)*, [1024 x %struct.ListManager.3*], [1024 x %struct.NodeManager.4*], [1024 x i8*], i8*, %struct.RandState.5*, i8*, void (i8*, i8*)*, void (i8*)*, [2048 x i8], [32 x i64], i32, i64, i8*, i32, i32, i64 }
%struct.PreallocatedMemoryChunk.1 = type { i8*, i8*, i64 }
%struct.__va_list_tag.2 = type { i32, i32, i8*, i8* }
%struct.ListManager.3 = type { [131072 x i8*], i64, i64, i32, i32, i32, %struct.LLVMRuntime.6* }
%struct.NodeManager.4 = type <{ %struct.LLVMRuntime.6*, i32, i32, i32, i32, %struct.ListManager.3*, %struct.ListManager.3*, %struct.ListManager.3*, i32, [4 x i8] }>
%struct.RandState.5 = type { i32, i32, i32, i32, i32 }
%struct.range_task_helper_context = type { %struct.RuntimeContext.7*, void (%struct.RuntimeContext.7*, i8*)*, void (%struct.RuntimeContext.7*, i8*, i32)*, void (%struct.RuntimeContext.7*, i8*)*, i64, i32, i32, i32, i32 }

; Function Attrs: nounwind
define void @k_c138_0_kernel_0_range_for(%struct.RuntimeContext.7* %context) local_unnamed_addr #0 {
entry:
  %0 = alloca %struct.range_task_helper_context, align 8
  %1 = bitcast %struct.range_task_helper_context* %0 to i8*
  call void @llvm.lifetime.start.p0i8(i64 56, i8* nonnull %1)
  %2 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 1
  %3 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 4
  %4 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 0
  store %struct.RuntimeContext.7* %context, %struct.RuntimeContext.7** %4, align 8
  store void (%struct.RuntimeContext.7*, i8*)* null, void (%struct.RuntimeContext.7*, i8*)** %2, align 8
  store i64 1, i64* %3, align 8
  %5 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 2
  store void (%struct.RuntimeContext.7*, i8*, i32)* @function_body, void (%struct.RuntimeContext.7*, i8*, i32)** %5, align 8
  %6 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 3
  store void (%struct.RuntimeContext.7*, i8*)* null, void (%struct.RuntimeContext.7*, i8*)** %6, align 8
  %7 = getelementptr inbounds %struct.range_task_helper_context, %struct.range_task_helper_context* %0, i64 0, i32 5
  %8 = bitcast i32* %7 to <4 x i32>*
  store <4 x i32> <i32 0, i32 1, i32 1, i32 1>, <4 x i32>* %8, align 8
  %9 = getelementptr inbounds %struct.RuntimeContext.7, %struct.RuntimeContext.7* %context, i64 0, i32 1
  %10 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %9, align 8
  %11 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %10, i64 0, i32 10
  %12 = load void (i8*, i32, i32, i8*, void (i8*, i32, i32)*)*, void (i8*, i32, i32, i8*, void (i8*, i32, i32)*)** %11, align 8
  %13 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %10, i64 0, i32 9
  %14 = load i8*, i8** %13, align 8
  call void %12(i8* noundef %14, i32 noundef 1, i32 noundef 1, i8* noundef nonnull %1, void (i8*, i32, i32)* noundef nonnull @cpu_parallel_range_for_task) #0
  call void @llvm.lifetime.end.p0i8(i64 56, i8* nonnull %1)
  ret void
}

; Function Attrs: nofree nosync nounwind
define internal void @function_body(%struct.RuntimeContext.7* %0, i8* nocapture readnone %1, i32 %2) #1 {
allocs:
  %3 = alloca [8 x double], align 8
  %4 = bitcast [8 x double]* %3 to i8*
  %5 = alloca [8 x double], align 8
  %6 = bitcast [8 x double]* %5 to i8*
  %7 = alloca [8 x double], align 8
  %8 = shl i32 %2, 9
  %9 = add i32 %8, 512
  %10 = tail call i32 @llvm.smin.i32(i32 %9, i32 1)
  %11 = bitcast %struct.RuntimeContext.7* %0 to { i32, double }**
  %12 = load { i32, double }*, { i32, double }** %11, align 8
  %13 = getelementptr { i32, double }, { i32, double }* %12, i64 0, i32 0
  %14 = load i32, i32* %13, align 4
  %15 = getelementptr { i32, double }, { i32, double }* %12, i64 0, i32 1
  %16 = load double, double* %15, align 8
  %neg = fneg reassoc ninf nsz double %16
  %17 = icmp slt i32 %8, %10
  br i1 %17, label %for_loop_body.lr.ph, label %after_for

for_loop_body.lr.ph:                              ; preds = %allocs
  %18 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 7
  %19 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 6
  %20 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 5
  %21 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 4
  %22 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 3
  %23 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 2
  %24 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 1
  %25 = getelementptr inbounds [8 x double], [8 x double]* %3, i64 0, i64 0
  %26 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 7
  %27 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 6
  %28 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 5
  %29 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 4
  %30 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 3
  %31 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 2
  %32 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 1
  %33 = getelementptr inbounds [8 x double], [8 x double]* %5, i64 0, i64 0
  %34 = getelementptr inbounds [8 x double], [8 x double]* %7, i64 0, i64 4
  %35 = getelementptr inbounds %struct.RuntimeContext.7, %struct.RuntimeContext.7* %0, i64 0, i32 1
  %36 = icmp sgt i32 %14, 0
  %37 = fdiv reassoc ninf nsz double -1.000000e+00, %16
  %38 = bitcast [8 x double]* %7 to <4 x double>*
  %39 = bitcast double* %34 to <4 x double>*
  %broadcast.splatinsert = insertelement <4 x double> poison, double %16, i64 0
  %broadcast.splat = shufflevector <4 x double> %broadcast.splatinsert, <4 x double> poison, <4 x i32> zeroinitializer
  %broadcast.splatinsert68 = insertelement <4 x double> poison, double %neg, i64 0
  %broadcast.splat69 = shufflevector <4 x double> %broadcast.splatinsert68, <4 x double> poison, <4 x i32> zeroinitializer
  %broadcast.splatinsert70 = insertelement <4 x double> poison, double %37, i64 0
  %broadcast.splat71 = shufflevector <4 x double> %broadcast.splatinsert70, <4 x double> poison, <4 x i32> zeroinitializer
  br label %for_loop_body

for_loop_body:                                    ; preds = %for_loop_body.lr.ph, %for_loop_test25.preheader
  %.02755 = phi i32 [ %8, %for_loop_body.lr.ph ], [ %110, %for_loop_test25.preheader ]
  %40 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %41 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %40, i64 0, i32 7, i64 0
  %42 = load i8*, i8** %41, align 8
  call void @llvm.memcpy.p0i8.p0i8.i64(i8* noundef nonnull align 8 dereferenceable(64) %4, i8* noundef nonnull align 8 dereferenceable(64) %42, i64 64, i1 false)
  %scevgep = getelementptr i8, i8* %42, i64 64
  call void @llvm.memcpy.p0i8.p0i8.i64(i8* noundef nonnull align 8 dereferenceable(64) %6, i8* noundef nonnull align 8 dereferenceable(64) %scevgep, i64 64, i1 false)
  %43 = bitcast i8* %42 to double*
  %44 = bitcast i8* %42 to <4 x double>*
  %45 = load <4 x double>, <4 x double>* %44, align 8
  %46 = fmul reassoc ninf nsz <4 x double> %45, <double 3.000000e-01, double 3.000000e-01, double 3.000000e-01, double 3.000000e-01>
  store <4 x double> %46, <4 x double>* %38, align 8
  %47 = getelementptr inbounds i8, i8* %42, i64 32
  %48 = bitcast i8* %47 to <4 x double>*
  %49 = load <4 x double>, <4 x double>* %48, align 8
  %50 = fmul reassoc ninf nsz <4 x double> %49, <double 3.000000e-01, double 3.000000e-01, double 3.000000e-01, double 3.000000e-01>
  store <4 x double> %50, <4 x double>* %39, align 8
  br i1 %36, label %vector.ph.preheader, label %for_loop_test25.preheader

vector.ph.preheader:                              ; preds = %for_loop_body
  br label %vector.ph

after_for.loopexit:                               ; preds = %for_loop_test25.preheader
  br label %after_for

after_for:                                        ; preds = %after_for.loopexit, %allocs
  ret void

for_loop_test25.preheader.loopexit:               ; preds = %after_for11
  br label %for_loop_test25.preheader

for_loop_test25.preheader:                        ; preds = %for_loop_test25.preheader.loopexit, %for_loop_body
  %51 = load double, double* %25, align 8
  %52 = load double, double* %33, align 8
  %53 = fadd reassoc ninf nsz double %52, %51
  store double %53, double* %43, align 8
  %54 = load double, double* %24, align 8
  %55 = load double, double* %32, align 8
  %56 = fadd reassoc ninf nsz double %55, %54
  %57 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %58 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %57, i64 0, i32 7, i64 0
  %59 = load i8*, i8** %58, align 8
  %60 = getelementptr inbounds i8, i8* %59, i64 8
  %61 = bitcast i8* %60 to double*
  store double %56, double* %61, align 8
  %62 = load double, double* %23, align 8
  %63 = load double, double* %31, align 8
  %64 = fadd reassoc ninf nsz double %63, %62
  %65 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %66 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %65, i64 0, i32 7, i64 0
  %67 = load i8*, i8** %66, align 8
  %68 = getelementptr inbounds i8, i8* %67, i64 16
  %69 = bitcast i8* %68 to double*
  store double %64, double* %69, align 8
  %70 = load double, double* %22, align 8
  %71 = load double, double* %30, align 8
  %72 = fadd reassoc ninf nsz double %71, %70
  %73 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %74 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %73, i64 0, i32 7, i64 0
  %75 = load i8*, i8** %74, align 8
  %76 = getelementptr inbounds i8, i8* %75, i64 24
  %77 = bitcast i8* %76 to double*
  store double %72, double* %77, align 8
  %78 = load double, double* %21, align 8
  %79 = load double, double* %29, align 8
  %80 = fadd reassoc ninf nsz double %79, %78
  %81 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %82 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %81, i64 0, i32 7, i64 0
  %83 = load i8*, i8** %82, align 8
  %84 = getelementptr inbounds i8, i8* %83, i64 32
  %85 = bitcast i8* %84 to double*
  store double %80, double* %85, align 8
  %86 = load double, double* %20, align 8
  %87 = load double, double* %28, align 8
  %88 = fadd reassoc ninf nsz double %87, %86
  %89 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %90 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %89, i64 0, i32 7, i64 0
  %91 = load i8*, i8** %90, align 8
  %92 = getelementptr inbounds i8, i8* %91, i64 40
  %93 = bitcast i8* %92 to double*
  store double %88, double* %93, align 8
  %94 = load double, double* %19, align 8
  %95 = load double, double* %27, align 8
  %96 = fadd reassoc ninf nsz double %95, %94
  %97 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %98 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %97, i64 0, i32 7, i64 0
  %99 = load i8*, i8** %98, align 8
  %100 = getelementptr inbounds i8, i8* %99, i64 48
  %101 = bitcast i8* %100 to double*
  store double %96, double* %101, align 8
  %102 = load double, double* %18, align 8
  %103 = load double, double* %26, align 8
  %104 = fadd reassoc ninf nsz double %103, %102
  %105 = load %struct.LLVMRuntime.6*, %struct.LLVMRuntime.6** %35, align 8
  %106 = getelementptr inbounds %struct.LLVMRuntime.6, %struct.LLVMRuntime.6* %105, i64 0, i32 7, i64 0
  %107 = load i8*, i8** %106, align 8
  %108 = getelementptr inbounds i8, i8* %107, i64 56
  %109 = bitcast i8* %108 to double*
  store double %104, double* %109, align 8
  %110 = add nsw i32 %.02755, 1
  %exitcond63.not = icmp eq i32 %110, %10
  br i1 %exitcond63.not, label %after_for.loopexit, label %for_loop_body

vector.ph:                                        ; preds = %vector.ph.preheader, %after_for11
  %.02553 = phi i32 [ %167, %after_for11 ], [ 0, %vector.ph.preheader ]
  br label %vector.body

vector.body:                                      ; preds = %vector.body, %vector.ph
  %index = phi i64 [ 0, %vector.ph ], [ %index.next, %vector.body ]
  %scevgep78 = getelementptr [8 x double], [8 x double]* %3, i64 0, i64 %index
  %scevgep7879 = bitcast double* %scevgep78 to <4 x double>*
  %wide.load = load <4 x double>, <4 x double>* %scevgep7879, align 8
  %scevgep82 = getelementptr [8 x double], [8 x double]* %5, i64 0, i64 %index
  %scevgep8283 = bitcast double* %scevgep82 to <4 x double>*
  %wide.load64 = load <4 x double>, <4 x double>* %scevgep8283, align 8
  %scevgep86 = getelementptr [8 x double], [8 x double]* %7, i64 0, i64 %index
  %scevgep8687 = bitcast double* %scevgep86 to <4 x double>*
  %wide.load65 = load <4 x double>, <4 x double>* %scevgep8687, align 8
  %111 = fmul reassoc ninf nsz <4 x double> %wide.load, <double 6.000000e-01, double 6.000000e-01, double 6.000000e-01, double 6.000000e-01>
  %112 = fmul reassoc ninf nsz <4 x double> %wide.load64, <double 8.000000e-01, double 8.000000e-01, double 8.000000e-01, double 8.000000e-01>
  %113 = fadd reassoc ninf nsz <4 x double> %112, %111
  %114 = call <4 x double> @llvm.fabs.v4f64(<4 x double> %113)
  %115 = fmul reassoc ninf nsz <4 x double> %114, %broadcast.splat
  %116 = fmul reassoc ninf nsz <4 x double> %wide.load65, <double 1.000000e-10, double 1.000000e-10, double 1.000000e-10, double 1.000000e-10>
  %117 = fcmp reassoc ninf nsz ogt <4 x double> %115, %116
  %118 = fmul reassoc ninf nsz <4 x double> %113, <double 6.000000e-01, double 6.000000e-01, double 6.000000e-01, double 6.000000e-01>
  %119 = fmul reassoc ninf nsz <4 x double> %113, <double 8.000000e-01, double 8.000000e-01, double 8.000000e-01, double 8.000000e-01>
  %120 = fsub reassoc ninf nsz <4 x double> %wide.load, %118
  %121 = fsub reassoc ninf nsz <4 x double> %wide.load64, %119
  %122 = fmul reassoc ninf nsz <4 x double> %120, %120
  %123 = fmul reassoc ninf nsz <4 x double> %121, %121
  %124 = fadd reassoc ninf nsz <4 x double> %122, %123
  %125 = call reassoc ninf nsz <4 x double> @llvm.sqrt.v4f64(<4 x double> %124)
  %126 = fcmp reassoc ninf nsz ule <4 x double> %125, zeroinitializer
  %127 = fmul reassoc ninf nsz <4 x double> %wide.load, %wide.load
  %128 = fmul reassoc ninf nsz <4 x double> %wide.load64, %wide.load64
  %129 = fadd reassoc ninf nsz <4 x double> %128, %127
  %130 = call reassoc ninf nsz <4 x double> @llvm.sqrt.v4f64(<4 x double> %129)
  %131 = fdiv reassoc ninf nsz <4 x double> %130, %125
  %132 = select <4 x i1> %117, <4 x i1> %126, <4 x i1> zeroinitializer
  %predphi = select <4 x i1> %132, <4 x double> zeroinitializer, <4 x double> %131
  %133 = fmul reassoc ninf nsz <4 x double> %predphi, %120
  %134 = fmul reassoc ninf nsz <4 x double> %predphi, %121
  %predphi66 = select <4 x i1> %117, <4 x double> %133, <4 x double> %wide.load
  %predphi67 = select <4 x i1> %117, <4 x double> %134, <4 x double> %wide.load64
  %135 = fmul reassoc ninf nsz <4 x double> %wide.load64, <double 1.000000e-03, double 1.000000e-03, double 1.000000e-03, double 1.000000e-03>
  %136 = fmul reassoc ninf nsz <4 x double> %wide.load, <double 1.000000e-03, double 1.000000e-03, double 1.000000e-03, double 1.000000e-03>
  %137 = fadd reassoc ninf nsz <4 x double> %predphi66, %135
  %138 = fadd reassoc ninf nsz <4 x double> %predphi67, %136
  %139 = fmul reassoc ninf nsz <4 x double> %137, %broadcast.splat69
  %140 = fmul reassoc ninf nsz <4 x double> %138, %broadcast.splat69
  %141 = fmul reassoc ninf nsz <4 x double> %wide.load64, <double 1.000000e-01, double 1.000000e-01, double 1.000000e-01, double 1.000000e-01>
  %142 = fmul reassoc ninf nsz <4 x double> %wide.load, <double 1.000000e-01, double 1.000000e-01, double 1.000000e-01, double 1.000000e-01>
  %143 = fsub reassoc ninf nsz <4 x double> %139, %141
  %144 = fsub reassoc ninf nsz <4 x double> %140, %142
  %145 = fmul reassoc ninf nsz <4 x double> %143, %143
  %146 = fmul reassoc ninf nsz <4 x double> %144, %144
  %147 = fadd reassoc ninf nsz <4 x double> %146, %145
  %148 = call reassoc ninf nsz <4 x double> @llvm.sqrt.v4f64(<4 x double> %147)
  %149 = fcmp reassoc ninf nsz ogt <4 x double> %148, %wide.load65
  %150 = fmul reassoc ninf nsz <4 x double> %137, %137
  %151 = fmul reassoc ninf nsz <4 x double> %138, %138
  %152 = fadd reassoc ninf nsz <4 x double> %151, %150
  %153 = call reassoc ninf nsz <4 x double> @llvm.sqrt.v4f64(<4 x double> %152)
  %154 = fcmp reassoc ninf nsz ueq <4 x double> %153, zeroinitializer
  %155 = fmul reassoc ninf nsz <4 x double> %143, %wide.load65
  %156 = fmul reassoc ninf nsz <4 x double> %144, %wide.load65
  %157 = fdiv reassoc ninf nsz <4 x double> %155, %148
  %158 = fdiv reassoc ninf nsz <4 x double> %156, %148
  %159 = fadd reassoc ninf nsz <4 x double> %157, %141
  %160 = fadd reassoc ninf nsz <4 x double> %158, %142
  %161 = fmul reassoc ninf nsz <4 x double> %159, %broadcast.splat71
  %162 = fmul reassoc ninf nsz <4 x double> %160, %broadcast.splat71
  %163 = select <4 x i1> %149, <4 x i1> %154, <4 x i1> zeroinitializer
  %predphi72 = select <4 x i1> %149, <4 x double> %161, <4 x double> %137
  %predphi74 = select <4 x i1> %149, <4 x double> %162, <4 x double> %138
  %predphi75 = select <4 x i1> %163, <4 x double> %138, <4 x double> %predphi74
  %predphi76 = select <4 x i1> %149, <4 x double> %157, <4 x double> %143
  %164 = fadd reassoc ninf nsz <4 x double> %predphi76, %predphi72
  %165 = select reassoc ninf nsz <4 x i1> %163, <4 x double> %137, <4 x double> %164
  store <4 x double> %165, <4 x double>* %scevgep7879, align 8
  store <4 x double> %predphi75, <4 x double>* %scevgep8283, align 8
  %index.next = add nuw nsw i64 %index, 4
  %166 = icmp eq i64 %index.next, 8
  br i1 %166, label %after_for11, label %vector.body, !llvm.loop !6

after_for11:                                      ; preds = %vector.body
  %167 = add nuw nsw i32 %.02553, 1
  %exitcond58.not = icmp eq i32 %167, %14
  br i1 %exitcond58.not, label %for_loop_test25.preheader.loopexit, label %vector.ph
}

; Function Attrs: alwaysinline mustprogress nounwind uwtable
define internal void @cpu_parallel_range_for_task(i8* nocapture noundef readonly %0, i32 noundef %1, i32 noundef %2) #2 {
  %4 = alloca %struct.RuntimeContext.7, align 8
  %.sroa.0.0..sroa_cast = bitcast i8* %0 to %struct.RuntimeContext.7**
  %.sroa.0.0.copyload = load %struct.RuntimeContext.7*, %struct.RuntimeContext.7** %.sroa.0.0..sroa_cast, align 8
  %.sroa.4.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 8
  %.sroa.4.0..sroa_cast = bitcast i8* %.sroa.4.0..sroa_idx to void (%struct.RuntimeContext.7*, i8*)**
  %.sroa.4.0.copyload = load void (%struct.RuntimeContext.7*, i8*)*, void (%struct.RuntimeContext.7*, i8*)** %.sroa.4.0..sroa_cast, align 8
  %.sroa.5.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 16
  %.sroa.5.0..sroa_cast = bitcast i8* %.sroa.5.0..sroa_idx to void (%struct.RuntimeContext.7*, i8*, i32)**
  %.sroa.5.0.copyload = load void (%struct.RuntimeContext.7*, i8*, i32)*, void (%struct.RuntimeContext.7*, i8*, i32)** %.sroa.5.0..sroa_cast, align 8
  %.sroa.7.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 24
  %.sroa.7.0..sroa_cast = bitcast i8* %.sroa.7.0..sroa_idx to void (%struct.RuntimeContext.7*, i8*)**
  %.sroa.7.0.copyload = load void (%struct.RuntimeContext.7*, i8*)*, void (%struct.RuntimeContext.7*, i8*)** %.sroa.7.0..sroa_cast, align 8
  %.sroa.8.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 32
  %.sroa.8.0..sroa_cast = bitcast i8* %.sroa.8.0..sroa_idx to i64*
  %.sroa.8.0.copyload = load i64, i64* %.sroa.8.0..sroa_cast, align 8
  %.sroa.9.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 40
  %.sroa.9.0..sroa_cast = bitcast i8* %.sroa.9.0..sroa_idx to i32*
  %.sroa.9.0.copyload = load i32, i32* %.sroa.9.0..sroa_cast, align 8
  %.sroa.12.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 44
  %.sroa.12.0..sroa_cast = bitcast i8* %.sroa.12.0..sroa_idx to i32*
  %.sroa.12.0.copyload = load i32, i32* %.sroa.12.0..sroa_cast, align 4
  %.sroa.15.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 48
  %.sroa.15.0..sroa_cast = bitcast i8* %.sroa.15.0..sroa_idx to i32*
  %.sroa.15.0.copyload = load i32, i32* %.sroa.15.0..sroa_cast, align 8
  %.sroa.17.0..sroa_idx = getelementptr inbounds i8, i8* %0, i64 52
  %.sroa.17.0..sroa_cast = bitcast i8* %.sroa.17.0..sroa_idx to i32*
  %.sroa.17.0.copyload = load i32, i32* %.sroa.17.0..sroa_cast, align 4
  %5 = alloca i8, i64 %.sroa.8.0.copyload, align 8
  %.not = icmp eq void (%struct.RuntimeContext.7*, i8*)* %.sroa.4.0.copyload, null
  br i1 %.not, label %7, label %6

6:                                                ; preds = %3
  call void %.sroa.4.0.copyload(%struct.RuntimeContext.7* noundef %.sroa.0.0.copyload, i8* noundef nonnull %5) #0
  br label %7

7:                                                ; preds = %6, %3
  %8 = bitcast %struct.RuntimeContext.7* %.sroa.0.0.copyload to i8*
  %9 = bitcast %struct.RuntimeContext.7* %4 to i8*
  call void @llvm.memcpy.p0i8.p0i8.i64(i8* noundef nonnull align 8 dereferenceable(32) %9, i8* noundef nonnull align 8 dereferenceable(32) %8, i64 32, i1 false)
  %10 = getelementptr inbounds %struct.RuntimeContext.7, %struct.RuntimeContext.7* %4, i64 0, i32 2
  store i32 %1, i32* %10, align 8
  switch i32 %.sroa.17.0.copyload, label %.loopexit [
    i32 1, label %11
    i32 -1, label %19
  ]

11:                                               ; preds = %7
  %12 = mul nsw i32 %.sroa.15.0.copyload, %2
  %13 = add nsw i32 %12, %.sroa.9.0.copyload
  %14 = add nsw i32 %13, %.sroa.15.0.copyload
  %15 = call i32 @llvm.smin.i32(i32 %.sroa.12.0.copyload, i32 %14)
  %16 = icmp slt i32 %13, %15
  br i1 %16, label %.lr.ph.preheader, label %.loopexit

.lr.ph.preheader:                                 ; preds = %11
  br label %.lr.ph

.lr.ph:                                           ; preds = %.lr.ph.preheader, %.lr.ph
  %.02039 = phi i32 [ %17, %.lr.ph ], [ %13, %.lr.ph.preheader ]
  call void %.sroa.5.0.copyload(%struct.RuntimeContext.7* noundef nonnull %4, i8* noundef nonnull %5, i32 noundef %.02039) #0
  %17 = add nsw i32 %.02039, 1
  %18 = icmp slt i32 %17, %15
  br i1 %18, label %.lr.ph, label %.loopexit.loopexit, !llvm.loop !8

19:                                               ; preds = %7
  %20 = mul nsw i32 %.sroa.15.0.copyload, %2
  %21 = sub nsw i32 %.sroa.12.0.copyload, %20
  %22 = mul nsw i32 %21, %.sroa.15.0.copyload
  %23 = call i32 @llvm.smax.i32(i32 %.sroa.9.0.copyload, i32 %22)
  %.not25.not40 = icmp sgt i32 %21, %23
  br i1 %.not25.not40, label %.lr.ph42.preheader, label %.loopexit

.lr.ph42.preheader:                               ; preds = %19
  br label %.lr.ph42

.lr.ph42:                                         ; preds = %.lr.ph42.preheader, %.lr.ph42
  %.0.in41 = phi i32 [ %.0, %.lr.ph42 ], [ %21, %.lr.ph42.preheader ]
  %.0 = add nsw i32 %.0.in41, -1
  call void %.sroa.5.0.copyload(%struct.RuntimeContext.7* noundef nonnull %4, i8* noundef nonnull %5, i32 noundef %.0) #0
  %.not25.not = icmp sgt i32 %.0, %23
  br i1 %.not25.not, label %.lr.ph42, label %.loopexit.loopexit47, !llvm.loop !10

.loopexit.loopexit:                               ; preds = %.lr.ph
  br label %.loopexit

.loopexit.loopexit47:                             ; preds = %.lr.ph42
  br label %.loopexit

.loopexit:                                        ; preds = %.loopexit.loopexit47, %.loopexit.loopexit, %19, %11, %7
  %.not24 = icmp eq void (%struct.RuntimeContext.7*, i8*)* %.sroa.7.0.copyload, null
  br i1 %.not24, label %25, label %24

24:                                               ; preds = %.loopexit
  call void %.sroa.7.0.copyload(%struct.RuntimeContext.7* noundef %.sroa.0.0.copyload, i8* noundef nonnull %5) #0
  br label %25

25:                                               ; preds = %24, %.loopexit
  ret void
}

; Function Attrs: argmemonly mustprogress nocallback nofree nounwind willreturn
declare void @llvm.memcpy.p0i8.p0i8.i64(i8* noalias nocapture writeonly, i8* noalias nocapture readonly, i64, i1 immarg) #3

; Function Attrs: mustprogress nocallback nofree nosync nounwind readnone speculatable willreturn
declare i32 @llvm.smin.i32(i32, i32) #4

; Function Attrs: argmemonly nocallback nofree nosync nounwind willreturn
declare void @llvm.lifetime.start.p0i8(i64 immarg, i8* nocapture) #5

; Function Attrs: argmemonly nocallback nofree nosync nounwind willreturn
declare void @llvm.lifetime.end.p0i8(i64 immarg, i8* nocapture) #5

; Function Attrs: nocallback nofree nosync nounwind readnone speculatable willreturn
declare i32 @llvm.smax.i32(i32, i32) #6

; Function Attrs: nocallback nofree nosync nounwind readnone speculatable willreturn
declare <4 x double> @llvm.fabs.v4f64(<4 x double>) #6

; Function Attrs: nocallback nofree nosync nounwind readnone speculatable willreturn
declare <4 x double> @llvm.sqrt.v4f64(<4 x double>) #6

attributes #0 = { nounwind }
attributes #1 = { nofree nosync nounwind }
attributes #2 = { alwaysinline mustprogress nounwind uwtable "frame-pointer"="all" "min-legal-vector-width"="0" "no-trapping-math"="true" "stack-protector-buffer-size"="8" "target-cpu"="x86-64" "target-features"="+cx8,+fxsr,+mmx,+sse,+sse2,+x87" "tune-cpu"="generic" }
attributes #3 = { argmemonly mustprogress nocallback nofree nounwind willreturn }
attributes #4 = { mustprogress nocallback nofree nosync nounwind readnone speculatable willreturn }
attributes #5 = { argmemonly nocallback nofree nosync nounwind willreturn }
attributes #6 = { nocallback nofree nosync nounwind readnone speculatable willreturn }

!llvm.ident = !{!0}
!llvm.module.flags = !{!1, !2, !3, !4, !5}

!0 = !{!"Ubuntu clang version 14.0.6"}
!1 = !{i32 1, !"wchar_size", i32 4}
!2 = !{i32 7, !"PIC Level", i32 2}
!3 = !{i32 7, !"PIE Level", i32 2}
!4 = !{i32 7, !"uwtable", i32 1}
!5 = !{i32 7, !"frame-pointer", i32 2}
!6 = distinct !{!6, !7}
!7 = !{!"llvm.loop.isvectorized", i32 1}
!8 = distinct !{!8, !9}
!9 = !{!"llvm.loop.mustprogress"}
!10 = distinct !{!10, !9}
